"""play_frames stops at a latched fault and says why (found by mutation testing of
nsa/live/drive.py, docs/results/safety_mutation.md: deleting its fault check passed every test)."""

from __future__ import annotations

import numpy as np

from nsa.live.drive import play_frames
from robot.config import load_rig
from robot.safety import SafetyGate
from robot.simulated import MockBackend
from tests.robot.conftest import ManualClock

RIG = load_rig()


_Clock = ManualClock  # the robot tests' manual clock (tests/robot/conftest.py)


def test_a_fault_mid_playout_stops_the_frames_and_names_the_fault() -> None:
    clock = _Clock()
    mock = MockBackend(RIG, clock=clock)
    gate = SafetyGate(mock, RIG, clock=clock, sleep=clock.sleep)
    neutral = np.array([s.neutral for s in RIG.servos])
    q = np.tile(neutral, (60, 1))

    def after_frame(k: int) -> None:
        clock.t += 1 / RIG.frame_rate
        if k == 9:
            mock.inject("overload", "jaw")  # reported by the state read of frame 10

    played = play_frames(gate, q, after_frame=after_frame)
    assert played.frames == 11 and played.stop_reason is not None
    assert played.stop_reason.startswith("backend fault") and "overload" in played.stop_reason
    assert len(mock.writes) == 11  # nothing written after the fault
    assert not any(mock.torque.values())
