"""play_frames stops at a latched fault and says why (found by mutation testing of
nsa/live/drive.py, docs/results/safety_mutation.md: deleting its fault check passed every test)."""

from __future__ import annotations

import numpy as np

from nsa.live.drive import play_frames
from robot.config import load_rig
from robot.safety import SafetyGate
from robot.simulated import MockBackend

RIG = load_rig()


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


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
