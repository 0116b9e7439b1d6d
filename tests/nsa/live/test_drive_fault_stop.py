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


def test_a_paced_playout_runs_at_the_frame_loops_priority_and_gives_it_back() -> None:
    # a replay on the bus at normal priority beside two CPU hogs missed its servos' reply deadlines
    # ("no servo answers" in 11 of 17 runs); live's frame loop already ran at FrameLoopPriority
    import os

    from nsa.live.output import FrameLoopPriority
    from nsa.live.timing import CycleTimer

    probe = FrameLoopPriority()
    probe.raise_()
    expected = probe.policy
    probe.restore()
    if expected is None:
        import pytest

        pytest.skip("this OS grants neither SCHED_FIFO nor a lower nice to this process")
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, os.nice(0))
    clock = _Clock()
    mock = MockBackend(RIG, clock=clock)
    gate = SafetyGate(mock, RIG, clock=clock, sleep=clock.sleep)
    q = np.tile(np.array([s.neutral for s in RIG.servos]), (3, 1))
    seen: list[tuple[int, int]] = []
    play_frames(gate, q, timer=CycleTimer(0.001), on_start=lambda: seen.append((os.sched_getscheduler(0), os.nice(0))))
    if expected.startswith("SCHED_FIFO"):
        assert seen == [(os.SCHED_FIFO, before[2])]
    else:
        assert seen[0][1] < before[2]
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, os.nice(0)) == before  # given back
    seen.clear()
    gate = SafetyGate(MockBackend(RIG, clock=clock), RIG, clock=clock, sleep=clock.sleep)
    play_frames(gate, q, on_start=lambda: seen.append((os.sched_getscheduler(0), os.nice(0))))  # not paced
    assert seen == [(before[0], before[2])]
