"""Tracks CSV in and out (nsa.io.mocap), the tracks import chain and a data set of tracks takes."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.dataset import Dataset
from nsa.errors import InputError
from nsa.io.audio import save_audio
from nsa.io.mocap import Tracks, declared_kind, read_tracks, write_tracks
from nsa.prep.tracks import load_tracks


def test_write_read_round_trip(tmp_path, rng) -> None:
    values = rng.uniform(0, 1, (40, 3))
    values[5, 1] = np.nan
    path = write_tracks(tmp_path / "t.csv", Tracks(("jawOpen", "eyeBlinkLeft", "browInnerUp"), values, 60.0))
    back = read_tracks(path)
    assert back.names == ("jawOpen", "eyeBlinkLeft", "browInnerUp") and back.fps == 60.0
    np.testing.assert_allclose(back.values, values, atol=1e-6)
    assert declared_kind(path) == "tracks"
    filled = load_tracks(path, fps=60)
    assert np.isfinite(filled.values).all()
    np.testing.assert_allclose(filled.values[5, 1], (values[4, 1] + values[6, 1]) / 2, atol=1e-6)


def test_channel_patterns_select_in_order(tmp_path) -> None:
    p = tmp_path / "ema.csv"
    p.write_text("time_s,TT_x,TT_y,TT_c4,UL_x,UL_y\n0,1,2,3,4,5\n0.01,1,2,3,4,5\n0.02,1,2,3,4,5\n")
    assert read_tracks(p, ["*_x", "*_y"]).names == ("TT_x", "UL_x", "TT_y", "UL_y")
    with pytest.raises(InputError, match=r"missing column '\*_z'") as e:
        read_tracks(p, ["*_z"])
    assert str(e.value.path) == str(p) and e.value.field == "*_z"


def test_missing_column_names_file_and_field(tmp_path) -> None:
    p = tmp_path / "t.csv"
    p.write_text("time_s,jawOpen\n0,0.1\n0.0166667,0.2\n0.0333333,0.3\n")
    with pytest.raises(InputError) as e:
        read_tracks(p, ["jawOpen", "eyeBlinkLeft"])
    msg = str(e.value)
    assert str(p) in msg and "eyeBlinkLeft" in msg and "\n" not in msg


def test_non_numeric_weight_names_row_and_column(tmp_path) -> None:
    p = tmp_path / "t.csv"
    p.write_text("time_s,jawOpen,eyeBlinkLeft\n0,0.1,0.0\n0.0166667,0.2,closed\n0.0333333,0.3,0.1\n")
    with pytest.raises(InputError) as e:
        read_tracks(p)
    assert e.value.field == "eyeBlinkLeft" and "'closed'" in str(e.value) and "row 2" in str(e.value)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_truncated_tracks_file_is_detected(tmp_path, rng) -> None:
    path = write_tracks(tmp_path / "t.csv", Tracks(("jawOpen",), rng.uniform(0, 1, (30, 1)), 60.0))
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:-5]) + "\n")
    with pytest.raises(InputError, match="truncated"):
        read_tracks(path)


def _tracks_take(folder, rel, rng, n=120, fps=60.0, sr=16000):
    (folder / rel).parent.mkdir(parents=True, exist_ok=True)
    write_tracks(folder / f"{rel}.csv", Tracks(("jawOpen", "eyeBlinkLeft"), rng.uniform(0, 1, (n, 2)), fps))
    save_audio(folder / f"{rel}.wav", rng.normal(0, 0.1, int(n / fps * sr)).astype(np.float32), sr)


def test_same_name_in_performer_folders_without_take_id(tmp_path, rng) -> None:
    """P01/laugh_1, P02/laugh_1 and no take_id: ids from the path, and tracks takes load."""
    for p in ("P01", "P02"):
        _tracks_take(tmp_path, f"{p}/laugh_1", rng)
    (tmp_path / "manifest.csv").write_text(
        "performer,action,audio,motion\n"
        "P01,laugh,P01/laugh_1.wav,P01/laugh_1.csv\nP02,laugh,P02/laugh_1.wav,P02/laugh_1.csv\n")
    ds = Dataset.load(tmp_path)
    assert [t.take_id for t in ds.takes] == ["P01_laugh_1", "P02_laugh_1"]
    tk = ds.load_take("P02_laugh_1")
    assert tk.kind == "tracks" and tk.channels == ("jawOpen", "eyeBlinkLeft")
    assert tk.markers.shape == (tk.n_frames, 2, 1) and tk.tracks.shape == (tk.n_frames, 2)


def test_manifest_kind_and_channels_columns(tmp_path, rng) -> None:
    n = 90
    p = tmp_path / "ema.csv"  # no '# kind' line: the manifest says what it is
    t = np.arange(n) / 100.0
    cols = rng.normal(0, 1, (n, 3))
    p.write_text("time_s,TT_x,TT_y,TT_c4\n" + "".join(f"{a},{b},{c},{d}\n" for a, (b, c, d) in zip(t, cols)))
    save_audio(tmp_path / "a.wav", rng.normal(0, 0.1, int(n / 100 * 16000)).astype(np.float32), 16000)
    (tmp_path / "manifest.csv").write_text(
        "take_id,performer,action,audio,motion,kind,channels\nx,F01,speech,a.wav,ema.csv,tracks,*_x *_y\n")
    tk = Dataset.load(tmp_path).load_take("x")
    assert tk.channels == ("TT_x", "TT_y") and tk.fps == 60 and tk.n_frames == 54
    (tmp_path / "manifest.csv").write_text(
        "take_id,performer,action,audio,motion,kind\nx,F01,speech,a.wav,ema.csv,blendshapes\n")
    with pytest.raises(InputError, match="kind must be one of markers, tracks") as e:
        Dataset.load(tmp_path)
    assert e.value.field == "kind"


def test_tracks_csv_read_as_markers_says_what_to_do(tmp_path, rng) -> None:
    p = tmp_path / "t.csv"
    p.write_text("time_s,jawOpen\n0,0.1\n0.0166667,0.2\n")
    from nsa.io.mocap import read_marker_csv

    with pytest.raises(InputError, match="kind: tracks"):
        read_marker_csv(p)
