"""The output thread (nsa.live.output.MotionOutput): a steady schedule, interpolation between
motion frames without running ahead of them, every command through the gate, the watchdog kept
running, a fault or an error stopping it and reaching the frame loop."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from nsa.live.output import ANCHOR_CREEP, STALE_FRAMES, MotionOutput, OutputStopped

PERIOD = 1 / 60


class VirtualTime:
    """A clock the output thread's sleep advances (the thread runs as fast as it can)."""

    def __init__(self) -> None:
        self.t = 100.0
        self.lock = threading.Lock()

    def __call__(self) -> float:
        with self.lock:
            return self.t

    def sleep(self, s: float) -> None:
        with self.lock:
            self.t += max(s, 0.0)


class RecordingGate:
    servo_names = ("a", "b")
    mode = "running"

    def __init__(self, clock: VirtualTime, stop_after: int, fail_at: int | None = None):
        self.clock = clock
        self.sent: list[tuple[float, np.ndarray]] = []
        self.ticks = 0
        self.fault = None
        self.stats = None
        self.stop_after = stop_after
        self.fail_at = fail_at
        self.done = threading.Event()

    def send_array(self, q: np.ndarray) -> np.ndarray:
        if self.fail_at is not None and len(self.sent) == self.fail_at:
            raise OSError("the serial port went away")
        self.sent.append((self.clock(), np.array(q, dtype=float)))
        if len(self.sent) >= self.stop_after:
            self.done.set()
        return np.asarray(q, dtype=float)

    def tick(self) -> dict[str, float]:
        self.ticks += 1
        return {}


def _run(out: MotionOutput, gate: RecordingGate) -> None:
    assert gate.done.wait(10.0), f"the output thread did not send: {out.error!r}"
    out.stop()


def test_schedule_interpolates_between_frames_and_never_runs_ahead():
    clock = VirtualTime()
    gate = RecordingGate(clock, stop_after=10**9)
    out = MotionOutput(gate, rate_hz=240, frame_period_s=PERIOD, clock=clock, sleep=clock.sleep,
                       realtime_priority=False)
    t0 = clock()
    for k in range(3):           # frames 0..2 arrive on time, one period apart
        clock.t = t0 + k * PERIOD
        out.put(k, np.array([float(k), -float(k)]))
    # halfway between frames 1 and 2 on the schedule: the average of the two
    np.testing.assert_allclose(out.target(t0 + 1.5 * PERIOD), [1.5, -1.5])
    # past the newest frame: held there, not extrapolated
    np.testing.assert_allclose(out.target(t0 + 4.2 * PERIOD), [2.0, -2.0])
    # a frame 12 ms late moves the schedule by ANCHOR_CREEP of a frame only
    clock.t = t0 + 3 * PERIOD + 0.012
    out.put(3, np.array([3.0, -3.0]))
    np.testing.assert_allclose(out.target(t0 + 2.5 * PERIOD), [2.5 - ANCHOR_CREEP, -2.5 + ANCHOR_CREEP])


def test_delay_moves_the_schedule_back():
    clock = VirtualTime()
    gate = RecordingGate(clock, stop_after=10**9)
    out = MotionOutput(gate, rate_hz=120, frame_period_s=PERIOD, delay_s=PERIOD / 2, clock=clock,
                       sleep=clock.sleep, realtime_priority=False)
    t0 = clock()
    out.put(0, np.zeros(2))
    clock.t = t0 + PERIOD
    out.put(1, np.ones(2))
    np.testing.assert_allclose(out.target(t0 + PERIOD), [0.5, 0.5])


def _put_schedule(out: MotionOutput, clock: VirtualTime, n: int) -> float:
    """Frames 0..n-1 (frame k = [k, -k]) arriving one frame period apart; the clock is put back
    at the first arrival."""
    t0 = clock()
    for k in range(n):
        clock.t = t0 + k * PERIOD
        out.put(k, np.array([float(k), -float(k)]))
    clock.t = t0
    return t0


def test_ticks_steadily_through_the_gate_and_interpolates():
    clock = VirtualTime()
    gate = RecordingGate(clock, stop_after=30)
    out = MotionOutput(gate, rate_hz=240, frame_period_s=PERIOD, clock=clock, sleep=clock.sleep,
                       realtime_priority=False)
    t0 = _put_schedule(out, clock, 8)     # the deque keeps the newest 8 frames
    out.start()
    _run(out, gate)
    times = np.array([t for t, _ in gate.sent])
    np.testing.assert_allclose(np.diff(times), 1 / 240, atol=1e-9)
    # each command is the schedule's interpolation (4 commands per frame at 240 Hz), capped at
    # the newest frame
    want = np.minimum((times - t0) / PERIOD, 7.0)
    np.testing.assert_allclose([q[0] for _, q in gate.sent], want, atol=1e-9)
    assert gate.ticks >= len(gate.sent)        # the watchdog ran on every tick
    assert out.stats()["sends"] == len(gate.sent)


def test_a_stalled_frame_loop_stops_the_sends_but_not_the_watchdog():
    clock = VirtualTime()
    gate = RecordingGate(clock, stop_after=10**9)
    out = MotionOutput(gate, rate_hz=120, frame_period_s=PERIOD, clock=clock, sleep=clock.sleep,
                       realtime_priority=False)
    t0 = _put_schedule(out, clock, 4)
    out.start()
    while gate.ticks < 200:              # 200 ticks = 1.7 s of virtual time
        pass
    out.stop()
    last = gate.sent[-1][0] - t0
    # sends continue for the newest frame's period plus STALE_FRAMES, then only ticks
    assert (3 + STALE_FRAMES) * PERIOD - 1 / 120 - 1e-9 <= last <= (3 + STALE_FRAMES) * PERIOD + 1e-9
    assert out.sender.idle_ticks > 150


def test_a_late_wakeup_skips_missed_deadlines_instead_of_bursting():
    clock = VirtualTime()
    gate = RecordingGate(clock, stop_after=30)
    calls = {"n": 0}

    def sleep(s: float) -> None:
        calls["n"] += 1
        clock.sleep(s + (0.1 if calls["n"] == 5 else 0.0))   # one 100 ms stall of the thread

    out = MotionOutput(gate, rate_hz=100, frame_period_s=PERIOD, clock=clock, sleep=sleep,
                       realtime_priority=False)
    t0 = _put_schedule(out, clock, 8)
    clock.t = t0 + 1000 * PERIOD         # a far-ahead frame, on schedule, keeps it from going stale
    out.put(1000, np.zeros(2))
    clock.t = t0
    out.start()
    _run(out, gate)
    gaps = np.diff([t for t, _ in gate.sent])
    assert gaps.max() == pytest.approx(0.11, abs=1e-6)
    assert gaps.min() >= 0.01 - 1e-9             # no burst of catch-up sends after the stall
    assert out.sender.late_ticks == 1


def test_an_error_in_the_thread_reaches_the_frame_loop():
    clock = VirtualTime()
    gate = RecordingGate(clock, stop_after=10**9, fail_at=3)
    out = MotionOutput(gate, rate_hz=100, frame_period_s=PERIOD, clock=clock, sleep=clock.sleep,
                       realtime_priority=False)
    _put_schedule(out, clock, 8)
    out.start()
    out._thread.join(5.0)
    with pytest.raises(OutputStopped, match="serial port went away"):
        out.check()
    out.stop()


def test_a_latched_gate_fault_stops_the_ticks():
    clock = VirtualTime()
    gate = RecordingGate(clock, stop_after=10**9)

    class Fault:
        message = "overheating"

    original = gate.send_array

    def send(q):
        r = original(q)
        if len(gate.sent) == 4:
            gate.fault = Fault()
        return r

    gate.send_array = send  # type: ignore[method-assign]
    out = MotionOutput(gate, rate_hz=100, frame_period_s=PERIOD, clock=clock, sleep=clock.sleep,
                       realtime_priority=False)
    _put_schedule(out, clock, 8)
    out.start()
    out._thread.join(5.0)
    assert not out._thread.is_alive()
    assert len(gate.sent) == 4
    out.stop()


def _in_thread(fn):
    box = {}
    t = threading.Thread(target=lambda: box.update(r=fn()))
    t.start()
    t.join(5.0)
    return box["r"]


def test_the_frame_loop_priority_is_raised_and_restored_and_a_worker_does_not_keep_real_time():

    from nsa.live.output import FRAME_LOOP_FIFO, FrameLoopPriority, background_priority

    def raised():
        before = (os.sched_getscheduler(0), os.getpriority(os.PRIO_PROCESS, 0))
        p = FrameLoopPriority()
        p.raise_()
        during = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
        worker = {}

        def work():
            background_priority()
            worker["sched"] = os.sched_getscheduler(0)

        w = threading.Thread(target=work)   # started while raised: inherits it, then drops it
        w.start()
        w.join(5.0)
        p.restore()
        after = (os.sched_getscheduler(0), os.getpriority(os.PRIO_PROCESS, 0))
        return p.policy, before, during, worker["sched"], after

    policy, before, during, worker, after = _in_thread(raised)
    print(f"[priority] granted: {policy}")
    if policy is None:  # nothing could be raised here: then nothing may have changed either
        assert during[0] == before[0]
    elif policy.startswith("SCHED_FIFO"):
        assert during == (os.SCHED_FIFO, FRAME_LOOP_FIFO)
    assert worker == os.SCHED_OTHER       # the selection worker never holds a core at real-time priority
    assert after == before
