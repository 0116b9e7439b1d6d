"""Live Link Face's own CSV export (Epic's iPhone ARKit app): ``Timecode,BlendShapeCount,`` the 52
weights with capitals, then head and eye rotations; SMPTE timecodes, no frame rate, dropped
frames absent. Read as tracks, put back on the frame grid, and driven through the ARKit map."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.arkit import ARKIT_NAMES, LIVE_LINK_POSE_NAMES
from nsa.errors import InputError
from nsa.io.mocap import LIVE_LINK_RATES, declared_kind, read_tracks
from nsa.prep.tracks import load_tracks
from nsa.retarget_tracks import load_tracks_map
from robot.config import load_rig

CHANNELS = [n[0].upper() + n[1:] for n in ARKIT_NAMES] + list(LIVE_LINK_POSE_NAMES)


def _timecode(frame: int, rate: int, start_s: int = 13 * 3600 + 59 * 60 + 58) -> str:
    s, f = divmod(frame, rate)
    s += start_s
    return f"{s // 3600 % 24:02d}:{s // 60 % 60:02d}:{s % 60:02d}:{f:02d}.{(frame * 7) % 1000:03d}"


def write_live_link(path, values: np.ndarray, rate: int = 60, drop: tuple[int, ...] = (),
                    start_s: int = 13 * 3600 + 59 * 60 + 58):
    lines = [",".join(["Timecode", "BlendShapeCount", *CHANNELS])]
    for k, row in enumerate(values):
        if k not in drop:
            lines.append(",".join([_timecode(k, rate, start_s), "61", *(f"{v:.8f}" for v in row)]))
    path.write_text("\r\n".join(lines) + "\r\n")
    return path


def _capture(n: int, rate: int) -> np.ndarray:
    t = np.arange(n) / rate
    v = np.zeros((n, len(CHANNELS)))
    v[:, CHANNELS.index("JawOpen")] = 0.5 - 0.5 * np.cos(2 * np.pi * t / 1.2)
    v[:, CHANNELS.index("EyeBlinkLeft")] = np.exp(-((t - 0.8) / 0.06) ** 2)
    v[:, CHANNELS.index("HeadPitch")] = 0.05 * np.sin(t)
    return v


@pytest.mark.parametrize("rate", [30, 60])
def test_rate_is_inferred_and_dropped_frames_are_gaps(tmp_path, rate) -> None:
    truth = _capture(2 * rate + 7, rate)
    drop = (5, rate + 3, rate + 4)  # one frame, and two in a row across the second boundary
    path = write_live_link(tmp_path / "take.csv", truth, rate, drop)
    assert declared_kind(path) == "tracks"
    tr = read_tracks(path)
    assert tr.fps == rate and tr.names == tuple(CHANNELS)  # Timecode, BlendShapeCount dropped
    assert tr.values.shape == truth.shape
    assert np.isnan(tr.values[list(drop)]).all()
    kept = [k for k in range(len(truth)) if k not in drop]
    np.testing.assert_allclose(tr.values[kept], truth[kept], atol=1e-8)
    # The import chain fills the short gaps and resamples to 60 fps.
    filled = load_tracks(path, fps=60.0)
    assert filled.fps == 60.0 and not np.isnan(filled.values).any()
    jaw = filled.values[:, CHANNELS.index("JawOpen")]
    t60 = np.arange(len(jaw)) / 60.0
    np.testing.assert_allclose(jaw, 0.5 - 0.5 * np.cos(2 * np.pi * t60 / 1.2), atol=0.02)


def test_take_across_midnight(tmp_path) -> None:
    truth = _capture(150, 60)
    tr = read_tracks(write_live_link(tmp_path / "m.csv", truth, 60, start_s=23 * 3600 + 59 * 60 + 59))
    np.testing.assert_allclose(tr.values, truth, atol=1e-8)


def test_live_link_channels_drive_the_rig_through_the_map(tmp_path) -> None:
    rig = load_rig()
    names = rig.servo_names
    limits = np.array([[s.min, s.max] for s in rig.servos])
    neutral = np.array([s.neutral for s in rig.servos])
    tr = load_tracks(write_live_link(tmp_path / "t.csv", _capture(120, 60)), fps=60.0)
    q = load_tracks_map().servos(tr.values, tr.names, names, limits, neutral)
    jaw = q[:, names.index("jaw")]
    assert jaw.max() > neutral[names.index("jaw")] + 0.3  # JawOpen = 1 opens the jaw
    assert q[:, names.index("lid_l")].max() > 0.8        # the blink closes the left lid
    np.testing.assert_allclose(q[:, [names.index(n) for n in ("neck_pitch", "neck_yaw", "neck_roll")]],
                               np.broadcast_to(neutral[[names.index(n) for n in ("neck_pitch", "neck_yaw",
                                                                                   "neck_roll")]],
                                               (len(q), 3)))  # head rotation: units unknown, not driven
    assert (q >= limits[:, 0] - 1e-12).all() and (q <= limits[:, 1] + 1e-12).all()


@pytest.mark.parametrize("edit, match", [
    (lambda rows: rows[:1] + [rows[1].replace(rows[1].split(",")[0], "13:59:58")] + rows[2:],
     r"data row 1: timecode '13:59:58' is not HH:MM:SS:FF"),
    (lambda rows: rows[:1] + [rows[2], rows[1]] + rows[3:], "timecodes must increase: data row 2"),
    (lambda rows: rows[:20], "less than one second"),
])
def test_bad_timecodes_are_one_line_errors(tmp_path, edit, match) -> None:
    path = write_live_link(tmp_path / "t.csv", _capture(90, 60))
    rows = path.read_text().splitlines()
    path.write_text("\n".join(edit(rows)) + "\n")
    with pytest.raises(InputError, match=match) as e:
        read_tracks(path)
    assert str(path) in str(e.value) and "Timecode" in str(e.value) and "\n" not in str(e.value)


# --- writing: synthesised blendshapes in the app's layout --------------------------------------
@settings(max_examples=25, deadline=None)
@given(rate=st.sampled_from(LIVE_LINK_RATES), frames=st.integers(1, 200), seed=st.integers(0, 2**31 - 1))
def test_written_live_link_reads_back_on_its_grid(tmp_path_factory, rate, frames, seed) -> None:
    from nsa.io.mocap import Tracks, write_live_link

    rng = np.random.default_rng(seed)
    names = ["jawOpen", "mouthSmileLeft", "HeadYaw"]  # a subset, and a pose channel
    values = rng.uniform(0, 1, (frames, len(names)))
    path = write_live_link(tmp_path_factory.mktemp("llf") / "out.csv", Tracks(names, values, rate))
    header = path.read_text().splitlines()[0].split(",")
    assert header[:3] == ["Timecode", "BlendShapeCount", "EyeBlinkLeft"] and len(header) == 2 + 61  # as the app
    if frames < rate:  # the reader needs a second of timecodes to know the rate
        return
    back = read_tracks(path)
    assert back.fps == rate and len(back.values) == frames
    col = {n.lower(): j for j, n in enumerate(back.names)}
    np.testing.assert_allclose(back.values[:, col["jawopen"]], values[:, 0], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(back.values[:, col["headyaw"]], values[:, 2], rtol=1e-5, atol=1e-6)
    absent = [col[n.lower()] for n in (*ARKIT_NAMES, *LIVE_LINK_POSE_NAMES) if n not in names]
    assert np.all(back.values[:, absent] == 0)  # a blendshape or rotation the tracks lack rests at 0


def test_live_link_refuses_what_it_cannot_hold(tmp_path) -> None:
    from nsa.io.mocap import Tracks, write_live_link

    with pytest.raises(InputError, match="frame rate"):
        write_live_link(tmp_path / "a.csv", Tracks(["jawOpen"], np.zeros((10, 1)), 100.0))
    with pytest.raises(InputError, match="TR_x"):
        write_live_link(tmp_path / "b.csv", Tracks(["jawOpen", "TR_x"], np.zeros((10, 2)), 60.0))
    assert not (tmp_path / "a.csv").exists() and not (tmp_path / "b.csv").exists()
