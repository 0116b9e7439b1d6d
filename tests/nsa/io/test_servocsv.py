"""The servo trajectory CSV: written and read back to the written precision, columns in any
order, a missing servo held at neutral, and bad files refused by name."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from nsa.errors import InputError
from nsa.io.servocsv import is_servo_csv, read_servo_csv, write_servo_csv

NAMES = ("jaw", "lid_l", "brow_inner_l")
NEUTRAL = (0.0, 0.2, -0.1)


@settings(derandomize=True, max_examples=20, deadline=None)
@given(st.integers(2, 40), st.sampled_from([30.0, 50.0, 60.0, 100.0]), st.integers(0, 2**31 - 1))
def test_write_then_read_round_trips(tmp_path_factory, n_frames: int, fps: float, seed: int) -> None:
    q = np.random.default_rng(seed).uniform(-1.5, 1.5, (n_frames, len(NAMES)))
    path = write_servo_csv(tmp_path_factory.mktemp("csv") / "servos.csv", NAMES, q, fps)
    back, fps_back = read_servo_csv(path, NAMES, NEUTRAL)
    assert fps_back == fps
    np.testing.assert_allclose(back, q, atol=5e-7)   # six decimals are written
    assert is_servo_csv(path, NAMES)


def test_columns_in_any_order_and_missing_servos_at_neutral(tmp_path: Path) -> None:
    p = tmp_path / "servo.csv"
    p.write_text("time_s,lid_l,jaw\n" + "".join(f"{k / 30:.6f},0.5,0.1\n" for k in range(10)))
    q, fps = read_servo_csv(p, NAMES, NEUTRAL)
    assert fps == pytest.approx(30.0) and q.shape == (10, 3)
    np.testing.assert_array_equal(q, np.tile([0.1, 0.5, -0.1], (10, 1)))


def test_bad_servo_files_are_refused_by_name(tmp_path: Path) -> None:
    p = tmp_path / "servo.csv"
    p.write_text("time_s,jaw,lip_up\n0,0,0\n0.1,0,0\n")
    with pytest.raises(InputError, match=r"servo.csv: header: unknown servo column\(s\) lip_up; servos are jaw"):
        read_servo_csv(p, NAMES, NEUTRAL)
    p.write_text("time_s,jaw\n0,0\n0.1,x\n")
    with pytest.raises(InputError, match="non-numeric"):
        read_servo_csv(p, NAMES, NEUTRAL)
    p.write_text("time_s,jaw\n0,0\n0.1,0\n0.5,0\n")
    with pytest.raises(InputError, match="time_s"):
        read_servo_csv(p, NAMES, NEUTRAL)
    with pytest.raises(InputError, match="not found"):
        read_servo_csv(tmp_path / "none.csv", NAMES, NEUTRAL)


def test_a_marker_csv_is_not_a_servo_csv(tmp_path: Path) -> None:
    p = tmp_path / "markers.csv"
    p.write_text("# units: mm\ntime_s,CHIN_X,CHIN_Y,CHIN_Z\n0,1,2,3\n")
    assert not is_servo_csv(p, NAMES)
    assert not is_servo_csv(tmp_path / "x.c3d", NAMES)
