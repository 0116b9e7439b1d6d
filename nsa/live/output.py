"""The output side of the live path on its own deadline clock.

Commands go to the safety gate every ``1 / rate_hz`` seconds, on absolute deadlines (a late tick
does not push the next one back), whatever synthesis, selection or the audio source are doing.
The frame loop only ``put``s motion frames; a ``PlayoutSchedule`` plays them on a schedule fitted
to their arrival (the earliest arrival, creeping later only slowly, so frames that come late by
an audio block or a slow selection do not shift the playout), interpolating linearly between
frames when the output runs faster than the motion frame rate and holding the newest frame when
the next one is late (never extrapolating past it). A ``DeadlineSender`` is the tick loop.

Two outputs use them, one per backend kind (docs/ARCHITECTURE.md):

- ``MotionOutput`` (here): a thread of the frame loop's process, for backends that live in that
  process (the in-process MuJoCo rig, the mock). Each command needs the interpreter lock, so a
  descheduled thread holding it delays the command.
- ``nsa.live.output_process.OutputProcess``: a process of its own that owns the serial port (the
  Dynamixel bus), fed through shared memory, with no interpreter lock in common with synthesis.

Every command still goes through the gate (its rate caps use the real time between sends), and
the sender runs the gate's watchdog: a frame loop that stops putting frames (``STALE_FRAMES``)
gets no more commands sent for it, so the gate's watchdog eases the head to neutral. A gate
fault or an exception in the thread is latched and raised in the frame loop by ``check()``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import math
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from nsa.live.cycle_trace import CycleTrace
from nsa.live.ports import Gate
from nsa.live.timing import LatencyHistogram

log = logging.getLogger(__name__)

# The playout schedule follows the earliest frame arrival at once, and later arrivals by at most
# this fraction of a frame period per frame: a source clock up to 5 % slower than the host's (a
# file fed by a busy machine) is tracked, while one late frame moves the schedule by 0.8 ms.
ANCHOR_CREEP = 0.05
# No frame for this many frame periods: the frame loop has stalled. The sender stops sending (it
# only runs the watchdog), so the gate's watchdog sees no new target and eases the head to
# neutral, as it would with no output thread.
STALE_FRAMES = 3.0
# The GIL hand-off interval while the output thread runs: CPython's default 5 ms would let a
# busy synthesis thread hold the interpreter for most of an output period.
SWITCH_INTERVAL_S = 0.0005
# The frame loop's niceness while an output runs (where allowed): the output thread needs the
# GIL for each command, and the frame loop decides the onset; descheduled, it delays both by a
# scheduler slice of the competing processes.
FRAME_LOOP_NICE = -10
# The frame loop's SCHED_FIFO priority while an output runs (where allowed): below the output's
# (the thread's 10, the process's 30), above every normal process, so the onset is detected and
# its gesture started however busy the machine is. Its selection worker (the costly scoring)
# drops back to normal scheduling at FRAME_LOOP_NICE.
FRAME_LOOP_FIFO = 5
# The slowest ticks kept for the stats (when, how late, how long), to tell a slow bus from a
# late wake-up.
SLOWEST_KEPT = 8
# The state reads after a send end this long before the next deadline (a gate that can bound
# them: ``set_read_deadline``), for the wake-up's jitter and the next tick's own work.
READ_GUARD_S = 0.0008
# The frame number ``put`` takes for the rest pose of a frame loop still waiting for its first
# audio (a device may take seconds to deliver its first block): the gate gets targets from a
# frame loop that is alive, so its watchdog does not trip (a false "no new target" at every
# start), and a frame loop that hangs before its first audio stops them as it would later.
REST_FRAME = -1


class OutputStopped(RuntimeError):
    """The output stopped on an error (it is the ``__cause__``, or named in the message)."""


def try_set_thread_nice(nice: int) -> int | None:
    """Set the calling thread's niceness (Linux: per thread) if the OS allows it; returns the
    previous one (None, changing nothing, if not allowed). Threads it starts inherit it."""
    if not hasattr(os, "setpriority"):
        return None
    try:
        before = os.getpriority(os.PRIO_PROCESS, 0)
        os.setpriority(os.PRIO_PROCESS, 0, nice)
        return before
    except (PermissionError, OSError):
        return None


def try_realtime_priority(priority: int = 10) -> bool:
    """Give the calling thread SCHED_FIFO ``priority`` if the OS allows it (Linux, with
    CAP_SYS_NICE or an ``rtprio`` limit); False, changing nothing, otherwise."""
    if not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (PermissionError, OSError):
        return False


class FrameLoopPriority:
    """Raise the calling thread (the frame loop) while an output runs: SCHED_FIFO
    ``FRAME_LOOP_FIFO`` where allowed, else nice ``FRAME_LOOP_NICE``, else nothing; ``restore()``
    puts it back. Threads it starts meanwhile inherit it (the audio feed)."""

    def __init__(self) -> None:
        self.policy: str | None = None
        self._nice_before: int | None = None
        self._sched_before: tuple[int, int] | None = None

    def raise_(self) -> None:
        if hasattr(os, "sched_getscheduler"):
            before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            if try_realtime_priority(FRAME_LOOP_FIFO):
                self._sched_before, self.policy = before, f"SCHED_FIFO {FRAME_LOOP_FIFO}"
                return
        self._nice_before = try_set_thread_nice(FRAME_LOOP_NICE)
        if self._nice_before is not None:
            self.policy = f"nice {FRAME_LOOP_NICE}"

    @property
    def nice(self) -> int | None:
        return FRAME_LOOP_NICE if self._nice_before is not None else None

    def restore(self) -> None:
        if self._sched_before is not None:
            os.sched_setscheduler(0, self._sched_before[0], os.sched_param(self._sched_before[1]))
            self._sched_before = None
        if self._nice_before is not None:
            try_set_thread_nice(self._nice_before)
            self._nice_before = None


def background_priority() -> None:
    """For a worker the frame loop starts (selection): normal scheduling at nice
    ``FRAME_LOOP_NICE`` if it inherited SCHED_FIFO, so long scoring never holds a core at
    real-time priority."""
    if hasattr(os, "sched_getscheduler") and os.sched_getscheduler(0) != os.SCHED_OTHER:
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            return
        try_set_thread_nice(FRAME_LOOP_NICE)


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _absolute_sleeper() -> Callable[[float], None] | None:
    """``sleep_until(t)`` on CLOCK_MONOTONIC (``time.monotonic``'s clock on Linux) with an
    absolute deadline: a thread preempted between reading the clock and going to sleep still
    wakes at ``t``, not that much later. None where libc's clock_nanosleep is not there."""
    name = ctypes.util.find_library("c")
    if name is None or not sys.platform.startswith("linux"):
        return None
    nanosleep = ctypes.CDLL(name, use_errno=True).clock_nanosleep
    monotonic, abstime, eintr = 1, 1, 4   # CLOCK_MONOTONIC, TIMER_ABSTIME, EINTR

    def sleep_until(t: float) -> None:
        sec = math.floor(t)
        ts = _Timespec(sec, int((t - sec) * 1e9))
        while nanosleep(monotonic, abstime, ctypes.byref(ts), None) == eintr:
            pass

    return sleep_until


def try_mlockall() -> bool:
    """Lock the calling process's pages in RAM (now and future) if the OS allows it, so a
    page-in never stalls a deadline; False, changing nothing, otherwise."""
    name = ctypes.util.find_library("c")
    if name is None or not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(name, use_errno=True)
    return bool(libc.mlockall(1 | 2) == 0)   # MCL_CURRENT | MCL_FUTURE


class PlayoutSchedule:
    """The frames kept (the newest ``keep``) and the schedule fitted to their arrival.

    ``frame_period_s`` is the motion frame period (1/fps); ``delay_s`` is added to the fitted
    schedule, so a frame arriving up to that late is still interpolated towards on time.
    """

    def __init__(self, frame_period_s: float, delay_s: float = 0.0, keep: int = 8):
        self.frame_period = float(frame_period_s)
        self.delay = float(delay_s)
        self._frames: deque[tuple[int, np.ndarray]] = deque(maxlen=keep)
        self._anchor: float | None = None   # when frame 0 is due, fitted to the arrivals
        self._t_put = 0.0
        self._rest: np.ndarray | None = None   # the pose before the first frame (REST_FRAME)
        self._lock = threading.Lock()
        self.held = 0   # targets with no newer frame to move towards

    def put(self, k: int, q: np.ndarray, now: float) -> None:
        """Motion frame ``k`` (counting up by one from 0 within a session), arrived at ``now``;
        ``k == REST_FRAME``: the pose to hold until frame 0 (it leaves the schedule unfitted)."""
        with self._lock:
            if k == REST_FRAME:
                if not self._frames:
                    self._rest, self._t_put = np.array(q, dtype=float), now
                return
            self._rest = None
            self._frames.append((k, np.array(q, dtype=float)))
            a = now - k * self.frame_period
            self._anchor = a if self._anchor is None else \
                min(a, self._anchor + ANCHOR_CREEP * self.frame_period)
            self._t_put = now

    def target(self, now: float) -> np.ndarray | None:
        """The pose due at ``now``: the frames interpolated on the fitted schedule; None when
        there is no frame yet or the newest is stale (nothing to send); before frame 0, the rest
        pose while it is fresh."""
        with self._lock:
            if now - self._t_put > STALE_FRAMES * self.frame_period:
                return None
            if not self._frames:
                return self._rest
            assert self._anchor is not None
            f = (now - self._anchor - self.delay) / self.frame_period
            frames = list(self._frames)
        k_new, q_new = frames[-1]
        if f >= k_new:
            self.held += 1
            return q_new
        for (k0, q0), (k1, q1) in zip(frames, frames[1:]):
            if k0 <= f < k1:
                w = (f - k0) / (k1 - k0)
                return q0 + w * (q1 - q0)
        return frames[0][1]   # the schedule is behind every frame kept: the oldest one


class DeadlineSender:
    """The tick loop: on absolute deadlines every ``1 / rate_hz`` s, send the schedule's target
    through the gate and run the gate's watchdog; ``run(poll)`` until ``poll()`` returns False
    or the gate latches a fault."""

    def __init__(self, gate: Gate, rate_hz: float, schedule: PlayoutSchedule, *,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 trace: CycleTrace | None = None, idle: Callable[[float], None] | None = None):
        """``trace`` records every tick's phases; ``idle(seconds_left)`` runs after each tick
        before the sleep (housekeeping in the slack). With the real clock and sleep, the sleep
        is to the absolute deadline."""
        if not rate_hz > 0:
            raise ValueError(f"output rate: expected > 0 Hz, got {rate_hz}")
        self.gate = gate
        self.period = 1.0 / float(rate_hz)
        self.schedule = schedule
        self.clock = clock
        self.sleep = sleep
        self._sleep_until = _absolute_sleeper() if clock is time.monotonic and sleep is time.sleep else None
        self.trace = trace
        self.idle = idle
        self.sends = 0
        self.late_ticks = 0          # ticks that woke a whole period or more after their deadline
        self.idle_ticks = 0          # ticks with nothing to send (no frame yet, or the loop stalled)
        self.worst_late_s = 0.0
        self.intervals = LatencyHistogram()
        self.send_times = LatencyHistogram()   # how long one send took (the bus write and reads)
        self.slowest: list[tuple[float, float, float]] = []   # (duration s, late s, at s) of the slowest ticks
        self._t_last_send: float | None = None

    def run(self, poll: Callable[[], bool]) -> None:
        gate, trace = self.gate, self.trace
        # a gate that can bound its state reads is told when each tick's must end
        bound_reads = getattr(gate, "set_read_deadline", None)
        deadline = woke = self.clock()
        while True:
            if trace is not None:
                trace.wake(deadline, woke)
            if not poll():
                break
            now = self.clock()
            late = now - deadline
            self.worst_late_s = max(self.worst_late_s, late)
            if late >= self.period:
                self.late_ticks += 1
                deadline = now   # skip the missed deadlines instead of sending a burst to catch up
            q = self.schedule.target(now)
            if q is None:
                self.idle_ticks += 1
            else:
                if bound_reads is not None:
                    bound_reads(deadline + self.period - READ_GUARD_S)
                t0 = self.clock()
                gate.send_array(q)
                if trace is not None:
                    trace.send(t0, self.clock(), getattr(gate, "cycle_marks", None))
                if self._t_last_send is not None:
                    self.intervals.record(now - self._t_last_send)
                self._t_last_send = now
                self.sends += 1
            gate.tick()
            self._note(now, late)
            if trace is not None:
                if q is None:   # a keep-alive write of the last goals counts as a write
                    marks = getattr(gate, "cycle_marks", None)
                    if marks is not None and marks[0] >= woke:
                        trace.send(math.nan, math.nan, marks)
                trace.end(self.clock())
            if gate.fault is not None:
                return
            deadline += self.period
            wait = deadline - self.clock()
            if self.idle is not None and wait > 0:
                self.idle(wait)
                wait = deadline - self.clock()
            if wait > 0:
                if self._sleep_until is not None:
                    self._sleep_until(deadline)
                else:
                    self.sleep(wait)
            woke = self.clock()

    def _note(self, start: float, late: float) -> None:
        took = self.clock() - start
        self.send_times.record(took)
        if len(self.slowest) < SLOWEST_KEPT or took > self.slowest[-1][0]:
            self.slowest.append((took, late, start))
            self.slowest.sort(reverse=True)
            del self.slowest[SLOWEST_KEPT:]

    def stats(self) -> dict[str, Any]:
        s = self.schedule
        return {"rate_hz": 1.0 / self.period, "delay_ms": 1e3 * s.delay, "sends": self.sends,
                "late_ticks": self.late_ticks, "held_sends": s.held, "idle_ticks": self.idle_ticks,
                "worst_late_ms": 1e3 * self.worst_late_s, "send_interval": self.intervals.to_dict(),
                "tick_time": self.send_times.to_dict(),
                "slowest_ticks": [{"ms": 1e3 * d, "late_ms": 1e3 * lt, "at_monotonic_s": t}
                                  for d, lt, t in self.slowest]}


class MotionOutput:
    """The output thread. ``start()``, then ``put(k, q)`` for motion frame k (rad,
    ``gate.servo_names`` order), ``check()`` each frame, ``stop()`` at the end; ``stats()`` for
    the record. ``frame_period_s`` and ``delay_s``: see ``PlayoutSchedule``."""

    def __init__(self, gate: Gate, rate_hz: float, frame_period_s: float, *, delay_s: float = 0.0,
                 realtime_priority: bool = True, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        self.schedule = PlayoutSchedule(frame_period_s, delay_s)
        self.sender = DeadlineSender(gate, rate_hz, self.schedule, clock=clock, sleep=sleep)
        self.gate = gate
        self.realtime_priority = realtime_priority
        self.clock = clock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.granted_priority = False
        self.frame_loop = FrameLoopPriority()

    # -- frame loop side ---------------------------------------------------------------------
    def start(self) -> None:
        """Start ticking (the watchdog only, until the first frame arrives)."""
        if self.realtime_priority:
            self.frame_loop.raise_()
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch, SWITCH_INTERVAL_S))
        self._thread = threading.Thread(target=self._run, name="nsa-output", daemon=True)
        self._thread.start()

    def put(self, k: int, q: np.ndarray) -> None:
        """Motion frame ``k`` (frames count up by one from 0 within a session)."""
        self.schedule.put(k, q, self.clock())

    def target(self, now: float) -> np.ndarray | None:
        return self.schedule.target(now)

    def check(self) -> None:
        """Raise what stopped the output thread, if anything did."""
        if self.error is not None:
            raise OutputStopped(f"the output thread stopped: {self.error}") from self.error

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
            sys.setswitchinterval(self._switch)
            self.frame_loop.restore()   # called from the frame loop, as start() was

    # -- output thread -------------------------------------------------------------------------
    def _run(self) -> None:
        if self.realtime_priority:
            self.granted_priority = try_realtime_priority()
        try:
            self.sender.run(lambda: not self._stop.is_set())
        except BaseException as e:  # noqa: BLE001 - latched, raised in the frame loop by check()
            self.error = e

    def stats(self) -> dict[str, Any]:
        return {**self.sender.stats(), "realtime_priority": self.granted_priority,
                "frame_loop_nice": self.frame_loop.nice, "frame_loop_priority": self.frame_loop.policy,
                "mode": "thread"}
