"""nsa.io.outputs: output paths resolved and refused before the work; re-runs keep foreign files."""

from __future__ import annotations

import os

import pytest

from nsa.errors import OutputError
from nsa.io.outputs import RECORD, output_file, output_folder, read_record, report_file


def test_a_folder_gets_the_default_name_inside(tmp_path) -> None:
    (tmp_path / "o").mkdir()
    assert output_file(tmp_path / "o", default_name="retarget.npz", suffixes=(".npz",)) == tmp_path / "o" / "retarget.npz"
    # a trailing separator names a folder that does not exist yet
    assert output_file(f"{tmp_path}/new/", default_name="detector.npz") == tmp_path / "new" / "detector.npz"
    assert not (tmp_path / "new").exists()  # checks create nothing


def test_suffixes_are_appended_or_refused(tmp_path) -> None:
    assert output_file(tmp_path / "r", default_name="x.npz", suffixes=(".npz",)).name == "r.npz"
    assert output_file(tmp_path / "r.json", default_name="x.npz", suffixes=(".npz",),
                       companions=(".json",)).name == "r.npz"
    assert output_file(tmp_path / "m", default_name="m.c3d", suffixes=(".c3d", ".csv")).name == "m.c3d"
    with pytest.raises(OutputError, match=r"expected a \.c3d or \.csv file, got '\.txt'"):
        output_file(tmp_path / "m.txt", default_name="m.c3d", suffixes=(".c3d", ".csv"))


def test_an_existing_file_or_its_sidecar_needs_force(tmp_path) -> None:
    (tmp_path / "r.json").write_text("{}")
    with pytest.raises(OutputError, match="r.json: -o: file exists; pass --force"):
        output_file(tmp_path / "r", default_name="x.npz", suffixes=(".npz",), companions=(".json",))
    assert output_file(tmp_path / "r", default_name="x.npz", suffixes=(".npz",), companions=(".json",),
                       force=True).name == "r.npz"
    assert (tmp_path / "r.json").read_text() == "{}"


def test_unwritable_places_are_refused_early(tmp_path) -> None:
    (tmp_path / "f").write_text("a file")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        output_file(tmp_path / "f" / "sub" / "m.npz", default_name="m.npz")
    with pytest.raises(OutputError, match="exists and is a file; expected a folder"):
        output_folder(tmp_path / "f")
    with pytest.raises(OutputError, match="is a folder; expected a file name"):
        report_file(tmp_path, "--md")
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            with pytest.raises(OutputError, match="no write permission"):
                output_file(ro / "m.npz", default_name="m.npz")
        finally:
            ro.chmod(0o700)


def test_a_non_empty_folder_needs_force_and_foreign_files_are_never_touched(tmp_path) -> None:
    out = tmp_path / "bank"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="folder is not empty.*notes.txt.*--force"):
        output_folder(out, writes=("*.npz", "bank.json"))
    plan = output_folder(out, force=True, writes=("*.npz", "bank.json"))
    for name in ("a.npz", "b.npz", "bank.json"):
        (out / name).write_text(name)
    plan.commit(["a.npz", "b.npz", "bank.json"])
    assert read_record(out) == {"a.npz", "b.npz", "bank.json"}
    # a re-run that writes fewer models removes only nsa's stale file
    plan = output_folder(out, force=True, writes=("*.npz", "bank.json"))
    assert plan.owned == {"a.npz", "b.npz", "bank.json"} and plan.foreign == {"notes.txt"}
    (out / "a.npz").write_text("new")
    (out / "bank.json").write_text("new")
    plan.commit([out / "a.npz", out / "bank.json"])
    assert sorted(p.name for p in out.iterdir()) == sorted([RECORD, "a.npz", "bank.json", "notes.txt"])
    assert (out / "notes.txt").read_text() == "mine"


def test_a_foreign_file_of_an_output_name_is_refused_even_with_force(tmp_path) -> None:
    out = tmp_path / "u"
    out.mkdir()
    (out / "laugh.npz").write_bytes(b"the user's own model")
    with pytest.raises(OutputError, match="laugh.npz was not written by nsa"):
        output_folder(out, force=True, writes=("*.npz", "bank.json"))
    assert (out / "laugh.npz").read_bytes() == b"the user's own model"


def test_work_folders_are_reused_without_force(tmp_path) -> None:
    out = tmp_path / "replay"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    plan = output_folder(out, reuse=True, writes=("servos.csv",))
    (out / "servos.csv").write_text("1")
    plan.commit(["servos.csv"])
    plan = output_folder(out, reuse=True, writes=("servos.csv",))  # own output: replaced freely
    assert plan.owned == {"servos.csv"}


def test_publish_moves_a_built_tree_in_and_keeps_foreign_files(tmp_path) -> None:
    out = tmp_path / "c"

    def build(tag: str, takes: list[str]):
        b = tmp_path / f".c.building-{tag}"
        (b / "audio").mkdir(parents=True)
        for t in takes:
            (b / "audio" / f"{t}.wav").write_text(tag)
        (b / "manifest.csv").write_text(tag)
        return b

    output_folder(out).publish(build("one", ["t1", "t2"]))
    assert read_record(out) == {"audio/t1.wav", "audio/t2.wav", "manifest.csv"}
    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="not empty"):
        output_folder(out, writes=("audio/*.wav", "manifest.csv"))
    (out / "audio" / "mine.wav").write_text("mine")
    with pytest.raises(OutputError, match="audio/mine.wav was not written by nsa"):
        output_folder(out, force=True, writes=("audio/*.wav", "manifest.csv"))
    (out / "audio" / "mine.wav").rename(out / "mine.wav")
    output_folder(out, force=True, writes=("audio/*.wav", "manifest.csv")).publish(build("two", ["t1"]))
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == sorted(
        [RECORD, "audio", "audio/t1.wav", "manifest.csv", "mine.wav", "notes.txt"])
    assert (out / "audio" / "t1.wav").read_text() == "two" and (out / "notes.txt").read_text() == "mine"
    assert not list(tmp_path.glob(".c.building-*"))


def test_a_work_folder_records_what_its_writer_wrote(tmp_path) -> None:
    out = tmp_path / "replay"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    plan = output_folder(out, reuse=True, writes=("servos.csv", "markers.c3d"))
    (out / "servos.csv").write_text("1")
    (out / "markers.c3d").write_text("2")
    plan.commit_new()
    assert read_record(out) == {"servos.csv", "markers.c3d"}
    # the next run replaces them without --force; the user's file is never taken for nsa's
    assert output_folder(out, reuse=True, writes=("servos.csv", "markers.c3d")).foreign == {"notes.txt"}
