"""Data set folders: manifest parsing, take loading, audio/motion length checks."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from nsa.dataset import Dataset, common_length, load_take, resolve_take
from nsa.errors import InputError
from nsa.features import samples_for_frames
from nsa.io.audio import save_audio
from nsa.markers import MARKER_NAMES


def test_corpus_manifest(small_dataset) -> None:
    ds = small_dataset
    assert len(ds) == 4 * 4 * 2
    assert ds.performers == ["P01", "P02", "P03", "P04"]
    assert ds.actions == ["cry", "laugh", "sneeze", "yawn"]
    assert [ds.sex_of(p) for p in ds.performers] == ["F", "M", "F", "M"]
    assert len(ds.select(performers=["P02"], actions=["laugh"])) == 2
    assert len(ds.select(sex="f")) == 16
    with pytest.raises(InputError, match="did you mean P01_laugh_01"):
        ds.get("P01_laugh_1")


def test_take_data_lengths(small_takes) -> None:
    for tk in small_takes:
        assert tk.markers.shape == (tk.n_frames, 30, 3) and tk.markers.dtype == np.float64
        assert tk.audio.dtype == np.float32 and tk.sr == 48000 and tk.fps == 60
        assert tk.audio.size == samples_for_frames(tk.n_frames, 48000, 60)
        assert np.isfinite(tk.markers).all()  # dropouts were filled


def _copy_take(src_ds, dst):
    rec = src_ds.takes[0]
    dst.mkdir()
    shutil.copy(rec.audio, dst / "a.wav")
    shutil.copy(rec.motion, dst / "m.c3d")
    (dst / "manifest.csv").write_text("performer,action,audio,motion\nX,laugh,a.wav,m.c3d\n")
    return Dataset.load(dst)


def test_length_mismatch_names_both_lengths(tmp_path, small_dataset) -> None:
    ds = _copy_take(small_dataset, tmp_path / "d")
    rec = ds.takes[0]
    assert rec.take_id == "m" and rec.sex == ""
    good = load_take(rec)
    save_audio(rec.audio, good.audio[: good.audio.size // 2], 48000)
    with pytest.raises(InputError) as e:
        load_take(rec)
    msg = str(e.value)
    assert f"{good.n_frames // 2} frames" in msg and f"{good.n_frames} frames" in msg and "m.c3d" in msg
    # within tolerance: trimmed to the common length
    save_audio(rec.audio, good.audio[:-2 * 800], 48000)
    assert load_take(rec).n_frames == good.n_frames - 2


def test_common_length() -> None:
    assert common_length(100, 104, 60) == 100
    with pytest.raises(InputError, match="100 frames.*120 frames"):
        common_length(100, 120, 60)


def test_bad_manifests(tmp_path) -> None:
    with pytest.raises(InputError, match="no manifest.csv"):
        Dataset.load(tmp_path)
    (tmp_path / "manifest.csv").write_text("performer,audio\nP,a.wav\n")
    with pytest.raises(InputError, match=r"missing column\(s\) \['action', 'motion'\]"):
        Dataset.load(tmp_path)
    (tmp_path / "manifest.csv").write_text("performer,action,audio,motion\nP,laugh,,m.c3d\n")
    with pytest.raises(InputError, match="line 2: empty audio"):
        Dataset.load(tmp_path)
    (tmp_path / "manifest.csv").write_text("performer,action,audio,motion\n")
    with pytest.raises(InputError, match="no takes"):
        Dataset.load(tmp_path)


def test_resolve_take(small_corpus, small_dataset) -> None:
    rec = small_dataset.takes[5]
    for spec, data in ((rec.take_id, small_corpus), (small_corpus / rec.take_id, None), (rec.motion, None),
                       (rec.audio, None)):
        _, got = resolve_take(spec, data)
        assert got == rec
    with pytest.raises(InputError, match="not a take"):
        resolve_take("nowhere/at/all")


def test_a_reduced_marker_set_loads_only_with_three_skull_markers(tmp_path, small_dataset) -> None:
    from nsa.io.mocap import Motion, read_motion, write_motion

    ds = _copy_take(small_dataset, tmp_path / "d")
    m = read_motion(ds.takes[0].motion)
    write_motion(tmp_path / "d" / "m.c3d", Motion(MARKER_NAMES[:29], m.points[:, :29], m.fps))
    assert load_take(ds.takes[0]).marker_names == MARKER_NAMES[:29]
    # NB and NT are the only skull markers left: no mapping fits, and no alignment could
    write_motion(tmp_path / "d" / "m.c3d", Motion(MARKER_NAMES[3:], m.points[:, 3:], m.fps))
    with pytest.raises(InputError, match="no mapping|missing"):
        load_take(ds.takes[0])


def test_take_ids_from_relative_paths(tmp_path) -> None:
    """A layout of per-performer folders with repeated file names gets unique ids from the paths;
    unique stems and explicit ids keep their old ids; a real clash is still an error."""
    rows = ["performer,action,audio,motion",
            "P01,laugh,P01/laugh_1.wav,mocap/P01/laugh_1.c3d",
            "P02,laugh,P02/laugh_1.wav,mocap/P02/laugh_1.c3d",
            "P02,cry,P02/cry_1.wav,mocap/P02/cry_1.c3d"]
    (tmp_path / "manifest.csv").write_text("\n".join(rows) + "\n")
    ds = Dataset.load(tmp_path)
    assert [t.take_id for t in ds.takes] == ["P01_laugh_1", "P02_laugh_1", "cry_1"]
    (tmp_path / "manifest.csv").write_text(
        "take_id,performer,action,audio,motion\nA,P01,laugh,a.wav,x/t.c3d\n,P02,laugh,b.wav,y/t.c3d\n"
        ",P02,cry,c.wav,y/u.c3d\n")
    assert [t.take_id for t in Dataset.load(tmp_path).takes] == ["A", "t", "u"]
    (tmp_path / "manifest.csv").write_text(
        "take_id,performer,action,audio,motion\nt,P01,laugh,a.wav,x/q.c3d\n,P02,laugh,b.wav,y/t.c3d\n")
    with pytest.raises(InputError, match="line 3: duplicate take_id 't'"):
        Dataset.load(tmp_path)


def test_clipped_takes_are_reported_once_for_the_set(tmp_path, small_dataset, caplog) -> None:
    """Three takes, two clipped: ``load_takes`` says so in one warning (count and the worst),
    not one per file; a single ``load_take`` still warns about its own file."""
    import logging

    src = small_dataset.takes[0]
    d = tmp_path / "d"
    d.mkdir()
    rows = []
    audio = load_take(src).audio
    for i, gain in enumerate((1.0, 50.0, 80.0)):
        save_audio(d / f"a{i}.wav", np.clip(audio * gain, -1, 1), 48000)
        shutil.copy(src.motion, d / f"m{i}.c3d")
        rows.append(f"X,laugh,a{i}.wav,m{i}.c3d")
    (d / "manifest.csv").write_text("performer,action,audio,motion\n" + "\n".join(rows) + "\n")
    ds = Dataset.load(d)
    with caplog.at_level(logging.WARNING):
        takes = ds.load_takes()
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    print(warnings)
    assert len(warnings) == 1 and "2 of 3 takes have clipped audio" in warnings[0] and "m2" in warnings[0]
    assert takes[0].clipped_fraction == 0.0 < takes[1].clipped_fraction < takes[2].clipped_fraction
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        load_take(ds.takes[2])
    assert any("a2.wav" in r.getMessage() and "clipped" in r.getMessage() for r in caplog.records)


def test_manifest_header_spaces_and_case(tmp_path, small_dataset) -> None:
    """A manifest written as the docs list the columns ("performer, action, audio, motion") or
    with capitalised names reads as the plain one; a name given twice that way is an error."""
    plain = _copy_take(small_dataset, tmp_path / "d")
    for header, row in (("performer, action, audio, motion", "X, laugh, a.wav, m.c3d"),
                        ("Performer,Action,Audio,Motion", "X,laugh,a.wav,m.c3d")):
        (tmp_path / "d" / "manifest.csv").write_text(f"{header}\n{row}\n")
        ds = Dataset.load(tmp_path / "d")
        assert ds.takes == plain.takes
    (tmp_path / "d" / "manifest.csv").write_text("performer,Action,action,audio,motion\nX,laugh,laugh,a.wav,m.c3d\n")
    with pytest.raises(InputError, match=r"column\(s\) \['action'\] appear more than once"):
        Dataset.load(tmp_path / "d")
    (tmp_path / "d" / "manifest.csv").write_text("performer,actoin,audio,motion\nX,laugh,a.wav,m.c3d\n")
    with pytest.raises(InputError, match=r"missing column\(s\) \['action'\].*the header has \['performer', 'actoin'"):
        Dataset.load(tmp_path / "d")


def test_manifest_mapping_file_is_relative_to_the_folder(tmp_path, small_dataset, monkeypatch) -> None:
    """``mapping = vx.toml`` names a file beside the manifest, as its audio and motion paths do,
    whatever the working directory; a bare name is still a config/mappings name."""
    from nsa.io.mocap import Motion, read_motion, write_motion

    ds = _copy_take(small_dataset, tmp_path / "d")
    m = read_motion(ds.takes[0].motion)
    write_motion(tmp_path / "d" / "vx.c3d", Motion(tuple(f"VX_{n}" for n in m.names), m.points, m.fps))
    (tmp_path / "d" / "maps").mkdir()
    (tmp_path / "d" / "maps" / "vx.toml").write_text(
        'name = "vx"\n[markers]\n' + "".join(f'{n} = "VX_{n}"\n' for n in MARKER_NAMES))
    (tmp_path / "d" / "manifest.csv").write_text(
        "performer,action,audio,motion,mapping\nX,laugh,a.wav,vx.c3d,maps/vx.toml\n")
    monkeypatch.chdir(tmp_path)  # not the data set folder
    rec = Dataset.load(tmp_path / "d").takes[0]
    assert rec.mapping == str(tmp_path / "d" / "maps" / "vx.toml")
    np.testing.assert_allclose(load_take(rec).markers, load_take(ds.takes[0]).markers)
    (tmp_path / "d" / "manifest.csv").write_text("performer,action,audio,motion,mapping\nX,laugh,a.wav,m.c3d,animface41\n")
    assert Dataset.load(tmp_path / "d").takes[0].mapping == "animface41"


def test_action_labels_like_the_four_are_warned_about(tmp_path, small_dataset, caplog) -> None:
    """"Laugh" or "crying" is not an action replay's classifier chooses: one warning naming the
    label and the one meant; a label unlike any of the four ("speech") and the four are silent."""
    import logging

    _copy_take(small_dataset, tmp_path / "d")
    rows = "X,Laugh,a.wav,m.c3d\nY,crying,a.wav,m2.c3d\nZ,speech,a.wav,m3.c3d\nW,yawn,a.wav,m4.c3d\n"
    (tmp_path / "d" / "manifest.csv").write_text("performer,action,audio,motion\n" + rows)
    with caplog.at_level(logging.WARNING):
        Dataset.load(tmp_path / "d")
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 2, warnings
    assert "'Laugh' (1 take(s))" in warnings[0] and "did you mean 'laugh'" in warnings[0]
    assert "'crying'" in warnings[1] and "did you mean 'cry'" in warnings[1]


def test_manifest_fps_that_disagrees_with_the_file_is_warned_about(tmp_path, small_dataset, caplog) -> None:
    """The manifest's fps is informational (the file's rate is used), but a 120 where the file is
    at 60 is a wrong export or a wrong manifest: one warning naming both. 60 (or none) is silent."""
    import logging

    _copy_take(small_dataset, tmp_path / "d")
    for fps, warned in (("120", True), ("60", False), ("", False)):
        (tmp_path / "d" / "manifest.csv").write_text(f"performer,action,audio,motion,fps\nX,laugh,a.wav,m.c3d,{fps}\n")
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            load_take(Dataset.load(tmp_path / "d").takes[0])
        msgs = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
        assert bool(msgs) == warned, msgs
        if warned:
            assert "the manifest says 120 fps but the file is at 60 fps" in msgs[0]
    # a whole set: one warning with the count, not one per take (as clipped audio)
    shutil.copy(tmp_path / "d" / "m.c3d", tmp_path / "d" / "m2.c3d")
    (tmp_path / "d" / "manifest.csv").write_text(
        "performer,action,audio,motion,fps\nX,laugh,a.wav,m.c3d,120\nX,laugh,a.wav,m2.c3d,120\n")
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        Dataset.load(tmp_path / "d").load_takes()
    msgs = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(msgs) == 1 and "2 of 2 takes' motion files are not at the manifest's fps (e.g. m: manifest 120, file 60" \
        in msgs[0], msgs
