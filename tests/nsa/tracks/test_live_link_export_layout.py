"""``write_live_link`` writes exactly the columns of a real Live Link Face export, in the export's
own order, which differs from ARKit's documented order: the app writes ``JawRight,JawLeft`` and
``MouthRight,MouthLeft`` (ARKit lists left first) and always all 61 values (52 weights + 9
head/eye rotations, ``BlendShapeCount`` 61). Tools that read the CSV by position (Blender add-ons,
Unity scripts) would swap left and right on a file in ARKit's order.

The header below is restated from a real export (Epic's Live Link Face app, take S07-001 of the
public repository alexdjulin/LiveLinkFace-CSV-Retarget-For-Motionbuilder; its licence is not stated,
so no copy of it is kept: the rows below are made in its layout)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from nsa.arkit import ARKIT_NAMES, LIVE_LINK_POSE_NAMES
from nsa.io.mocap import LIVE_LINK_CSV_COLUMNS, Tracks, read_tracks, write_live_link

EXPORT_HEADER = (
    "Timecode,BlendShapeCount,EyeBlinkLeft,EyeLookDownLeft,EyeLookInLeft,EyeLookOutLeft,EyeLookUpLeft,"
    "EyeSquintLeft,EyeWideLeft,EyeBlinkRight,EyeLookDownRight,EyeLookInRight,EyeLookOutRight,EyeLookUpRight,"
    "EyeSquintRight,EyeWideRight,JawForward,JawRight,JawLeft,JawOpen,MouthClose,MouthFunnel,MouthPucker,"
    "MouthRight,MouthLeft,MouthSmileLeft,MouthSmileRight,MouthFrownLeft,MouthFrownRight,MouthDimpleLeft,"
    "MouthDimpleRight,MouthStretchLeft,MouthStretchRight,MouthRollLower,MouthRollUpper,MouthShrugLower,"
    "MouthShrugUpper,MouthPressLeft,MouthPressRight,MouthLowerDownLeft,MouthLowerDownRight,MouthUpperUpLeft,"
    "MouthUpperUpRight,BrowDownLeft,BrowDownRight,BrowInnerUp,BrowOuterUpLeft,BrowOuterUpRight,CheekPuff,"
    "CheekSquintLeft,CheekSquintRight,NoseSneerLeft,NoseSneerRight,TongueOut,HeadYaw,HeadPitch,HeadRoll,"
    "LeftEyeYaw,LeftEyePitch,LeftEyeRoll,RightEyeYaw,RightEyePitch,RightEyeRoll"
).split(",")


def _distinct(names: tuple[str, ...], frames: int) -> np.ndarray:
    """A value per frame and channel that tells every channel apart (channel j: 0.01 j + 0.001 frame)."""
    return 0.01 * np.arange(len(names))[None, :] * 0.5 + 0.001 * np.arange(frames)[:, None]


def test_header_is_the_real_exports(tmp_path: Path) -> None:
    names = (*ARKIT_NAMES, *LIVE_LINK_POSE_NAMES)
    path = write_live_link(tmp_path / "t.csv", Tracks(names, _distinct(names, 3), 60.0))
    rows = list(csv.reader(path.read_text().splitlines()))
    assert rows[0] == EXPORT_HEADER and list(LIVE_LINK_CSV_COLUMNS) == EXPORT_HEADER[2:]
    assert all(r[1] == "61" and len(r) == 63 for r in rows[1:])


@pytest.mark.parametrize("held", ["all", "subset"])
def test_each_value_sits_under_its_own_name_by_position_and_round_trips(tmp_path: Path, held: str) -> None:
    names = (*ARKIT_NAMES, *LIVE_LINK_POSE_NAMES) if held == "all" else \
        ("jawLeft", "jawRight", "jawOpen", "mouthLeft", "mouthRight", "mouthSmileLeft")  # the bank's order
    values = _distinct(names, 90)
    path = write_live_link(tmp_path / "t.csv", Tracks(names, values, 60.0))
    # a tool reading by position, with the real export's header as its column map
    rows = list(csv.reader(path.read_text().splitlines()))[1:]
    at = {n.lower(): i for i, n in enumerate(EXPORT_HEADER)}
    for j, n in enumerate(names):
        got = np.array([float(r[at[n.lower()]]) for r in rows])
        np.testing.assert_allclose(got, values[:, j], rtol=1e-5, atol=1e-7, err_msg=n)
    back = read_tracks(path)
    assert back.fps == 60.0 and len(back.names) == 61 and back.values.shape == (90, 61)
    col = {n.lower(): j for j, n in enumerate(back.names)}
    np.testing.assert_allclose(back.values[:, [col[n.lower()] for n in names]], values, rtol=1e-5, atol=1e-7)
    rest = [col[n.lower()] for n in (*ARKIT_NAMES, *LIVE_LINK_POSE_NAMES) if n not in names]
    assert np.all(back.values[:, rest] == 0.0)


def _export_like(path: Path) -> Path:
    """Rows as the real export writes them at 60 fps capture with a 30 fps phone: frame numbers
    stepping by 2 across a second boundary, with a drifting sub-frame fraction."""
    lines = [",".join(EXPORT_HEADER)]
    frames = [(47, 47 + 2 * k) for k in range(13)]
    for k, (_, f) in enumerate(frames):
        s, ff = divmod(f, 60)
        vals = [f"{0.01 * j + 0.001 * k:.10f}" for j in range(61)]
        lines.append(",".join([f"12:27:{47 + s:02d}:{ff:02d}.{169 - k // 3:03d}", "61", *vals]))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_an_export_with_frames_stepping_by_two_reads_on_its_60_fps_grid(tmp_path: Path) -> None:
    path = _export_like(tmp_path / "e.csv")
    rows = list(csv.reader(path.read_text().splitlines()))[1:]
    back = read_tracks(path)
    assert back.fps == 60.0 and back.names == tuple(EXPORT_HEADER[2:])
    assert back.values.shape == (2 * len(rows) - 1, 61)
    np.testing.assert_allclose(back.values[::2], np.array([[float(v) for v in r[2:]] for r in rows]))
    assert np.isnan(back.values[1::2]).all()  # the frames between are gaps the import fills
