"""What a user is told when a capture nsa's team did not make does not import (session 31, C's
first hour on ../shared/data's AnimFace and Haskins EMA files). Every file here is generated in
the test: the shipped mappings' own source names, a few frames of numbers.

- A file of a known layout with one marker renamed or left out of the export was told that all 30
  canonical markers were missing and no mapping fitted ("markers ['FH_L', 'FH_C', ...] are missing
  and no mapping in config/mappings fits the file's ['Chin', 'Chin_L1', ...]"): now it is told which
  mapping it almost is and what that mapping lacks, with the file's closest name.
- A capture with too few skull markers (EMA through the shipped partial mapping) was told
  "markers: alignment needs ... say so with align = "none" in the capture mapping", naming neither
  the file nor the mapping (a shipped one, which a user edits in a copy).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nsa.errors import InputError
from nsa.io.audio import save_audio
from nsa.io.mocap import Motion, write_motion
from nsa.prep.markers import load_mapping, load_markers

SEED = 31


def _animface_csv(path: Path, rename: dict[str, str] | None = None, drop: tuple[str, ...] = ()) -> Path:
    """A 41-marker AnimFace-layout CSV (the mapping's 30 source names + 11 it leaves unused), 20
    frames, with ``rename`` applied to its names and ``drop`` left out."""
    sources = list(load_mapping("animface41").markers.values())
    names = [n for n in sources + [f"Unused_{i}" for i in range(11)] if n not in drop]
    pts = np.random.default_rng(SEED).normal(0, 50, (20, len(names), 3))
    rename = rename or {}
    return write_motion(path, Motion(tuple(rename.get(n, n) for n in names), pts, 60.0))


def test_a_known_layout_with_a_marker_renamed_is_told_which_mapping_and_which_name(tmp_path) -> None:
    path = _animface_csv(tmp_path / "jaw.csv", rename={"NoseTop": "Nose_Top"})
    with pytest.raises(InputError) as e:
        load_markers(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{path}: ")
    assert "mapping 'animface41' fits but for 'NoseTop' (the file has 'Nose_Top')" in msg, msg
    assert "animface41.toml" in msg                       # the file to copy
    assert "['FH_L'" not in msg                           # not the 30 canonical names it never had
    # given the mapping by name, the same near-miss is said
    with pytest.raises(InputError, match=r"mapping 'animface41' needs markers that the file lacks: 'NoseTop' "
                                         r"\(the file has 'Nose_Top'\)"):
        load_markers(path, mapping="animface41")


def test_a_known_layout_with_a_marker_left_out_is_told_which(tmp_path) -> None:
    path = _animface_csv(tmp_path / "cheeks.csv", drop=("Mouth_Up",))
    with pytest.raises(InputError) as e:
        load_markers(path)
    assert "mapping 'animface41' fits but for 'Mouth_Up':" in str(e.value), str(e.value)
    # the complete file still imports, so the advice is about that one marker
    assert len(load_markers(_animface_csv(tmp_path / "whole.csv")).names) == 30


def test_a_layout_far_from_every_mapping_keeps_the_general_advice(tmp_path) -> None:
    # a quarter of animface41's names or fewer: no near miss claimed
    sources = list(load_mapping("animface41").markers.values())
    path = _animface_csv(tmp_path / "other.csv", drop=tuple(sources[:8]))
    with pytest.raises(InputError) as e:
        load_markers(path)
    assert "fits but for" not in str(e.value)
    assert "no mapping in" in str(e.value) and "pass a mapping file" in str(e.value)


def _ema_csv(path: Path) -> Path:
    """The Haskins EMA layout's five mapped sensors, NAME_x/_y/_z in mm, 30 frames at 100 Hz."""
    names = tuple(load_mapping("ema_haskins").markers.values())
    pts = np.random.default_rng(SEED).normal(0, 10, (30, len(names), 3))
    return write_motion(path, Motion(names, pts, 100.0))


def test_too_few_skull_markers_names_the_file_and_the_shipped_mapping_to_copy(tmp_path) -> None:
    """`nsa sim play FILE --mapping ema_haskins` and `nsa retarget fit --markers FILE --mapping
    ema_haskins` (sim.playback.load_marker_file): the file and the mapping are named."""
    from robot.config import load_rig
    from sim.playback import load_marker_file

    path = _ema_csv(tmp_path / "F01_ema.csv")
    with pytest.raises(InputError) as e:
        load_marker_file(path, load_rig(), mapping="ema_haskins")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{path}: markers: alignment needs at least 3 skull markers")
    assert msg.endswith('say so with align = "none" in a copy of mapping \'ema_haskins\', used instead of it'), msg


def test_a_data_set_without_skull_markers_names_its_first_take_and_mapping(tmp_path) -> None:
    """`nsa train DIR` on EMA takes read as markers through the shipped partial mapping."""
    from nsa.dataset import Dataset
    from nsa.prep.pipeline import Preprocessor

    rows = ["take_id,performer,sex,action,take,audio,motion,mapping"]
    for p in ("F01", "M01"):
        _ema_csv(tmp_path / f"{p}.csv")
        save_audio(tmp_path / f"{p}.wav", np.zeros(int(0.3 * 48000), np.float32), 48000)
        rows.append(f"{p}_S01,{p},F,speech,1,{p}.wav,{p}.csv,ema_haskins")
    (tmp_path / "manifest.csv").write_text("\n".join(rows) + "\n")
    takes = Dataset.load(tmp_path).load_takes()
    with pytest.raises(InputError) as e:
        Preprocessor().fit(takes)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{tmp_path / 'F01.csv'}: markers: alignment needs"), msg
    assert "in a copy of mapping 'ema_haskins'" in msg


def _ema_manifest(folder: Path, channels_cell: str) -> Path:
    rows = ["take_id,performer,sex,action,take,audio,motion,kind,channels"]
    for p in ("F01", "M01"):
        names = ("TR", "TB")
        cols = ",".join(f"{n}_{a}" for n in names for a in "xyz")
        vals = np.random.default_rng(SEED).normal(0, 10, (30, 6))
        (folder / f"{p}.csv").write_text(f"time_s,{cols}\n" + "".join(
            f"{i / 100:.2f}," + ",".join(f"{v:.3f}" for v in row) + "\n" for i, row in enumerate(vals)))
        save_audio(folder / f"{p}.wav", np.zeros(int(0.3 * 48000), np.float32), 48000)
        rows.append(f"{p}_S01,{p},F,speech,1,{p}.wav,{p}.csv,tracks,{channels_cell}")
    (folder / "manifest.csv").write_text("\n".join(rows) + "\n")
    return folder


def test_a_manifest_row_with_more_cells_than_the_header_is_refused_not_cut(tmp_path) -> None:
    """channels written 'TR_x,TB_x' (a comma, unquoted) made the row one cell longer than the
    header; csv.DictReader kept the extra cell under None and the take trained on TR_x alone,
    without a word."""
    from nsa.dataset import Dataset

    folder = _ema_manifest(tmp_path, "TR_x,TB_x")
    with pytest.raises(InputError) as e:
        Dataset.load(folder)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{folder / 'manifest.csv'}: line 2 has 10 fields, the header 9"), msg
    assert "'TR_x TB_x'" in msg
    # spaces, as documented, load both channels; empty cells past the header (a spreadsheet's
    # trailing commas) carry nothing and are let be
    assert Dataset.load(_ema_manifest(tmp_path, "TR_x TB_x")).takes[0].channels == "TR_x TB_x"
    text = (folder / "manifest.csv").read_text().replace("TR_x,TB_x", "TR_x TB_x").replace("\n", ",,\n")
    (folder / "manifest.csv").write_text(text.replace("channels,,\n", "channels\n", 1))
    assert [t.channels for t in Dataset.load(folder).takes] == ["TR_x TB_x"] * 2


@pytest.mark.parametrize("sep, said", [(";", "semicolons"), ("\t", "tabs")])
def test_a_csv_with_another_separator_is_told_so(tmp_path, sep, said) -> None:
    """AnimFace's CSV as a spreadsheet saves it in a comma-decimal locale (';' between cells, ','
    in numbers) or as tab-separated text: the layout error said only which layouts exist."""
    text = _animface_csv(tmp_path / "jaw.csv").read_text()
    text = text.replace(",", sep).replace(".", ",") if sep == ";" else text.replace(",", sep)
    bare = tmp_path / "bare.csv"  # as AnimFace's files are: the header first
    bare.write_text("".join(line for line in text.splitlines(keepends=True) if not line.startswith("#")))
    with pytest.raises(InputError) as e:
        load_markers(bare)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{bare}: no marker layout nsa knows starts with")
    assert f"(cells separated by {said}: nsa reads commas between cells and '.' in numbers" in msg, msg
    (tmp_path / "noted.csv").write_text(text)  # nsa's own '# units' lines first: read as nsa's layout
    with pytest.raises(InputError) as e:
        load_markers(tmp_path / "noted.csv")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{tmp_path / 'noted.csv'}: the header 'time_s{repr(sep)[1:-1]}"), msg
    assert f"(line 4) is one cell (cells separated by {said}:" in msg, msg


def test_a_time_column_in_other_units_is_named(tmp_path) -> None:
    path = _animface_csv(tmp_path / "jaw.csv")
    lines = path.read_text().replace("time_s,", "time_ms,", 1).splitlines(keepends=True)
    path.write_text("".join(line for line in lines if not line.startswith("#")))
    with pytest.raises(InputError, match=r"\(a time column 'time_ms': nsa reads 'time_s', in seconds\)"):
        load_markers(path)


def test_a_channel_pattern_in_the_wrong_case_is_told_so(tmp_path) -> None:
    """The EMA manifest's channels `*_X *_Y *_Z` for a file of TR_x ... columns: 'missing column
    '*_X'' and all 48 columns listed; the case was the problem."""
    from nsa.io.mocap import read_tracks

    path = tmp_path / "ema.csv"
    path.write_text("time_s,TR_x,TR_y,TB_x,TB_y\n" + "".join(f"{i / 100:.2f},1,2,3,4\n" for i in range(10)))
    assert read_tracks(path, columns=["*_x"]).names == ("TR_x", "TB_x")
    with pytest.raises(InputError) as e:
        read_tracks(path, columns=["*_X"])
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{path}: *_X: missing column '*_X' (names and patterns match with "
                                              "case; in another case it matches ['TR_x', 'TB_x'])"), msg
    with pytest.raises(InputError) as e:  # nothing in any case: no such claim
        read_tracks(path, columns=["JAW_*"])
    assert "another case" not in str(e.value)
