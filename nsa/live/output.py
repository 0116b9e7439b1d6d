"""The output side of the live path on its own deadline clock.

A dedicated thread sends one command to the safety gate every ``1 / rate_hz`` seconds, on
absolute deadlines (a late tick does not push the next one back), whatever synthesis, selection
or the audio source are doing. The frame loop only ``put``s motion frames; the thread plays them
on a schedule fitted to their arrival (the earliest arrival, creeping later only slowly, so
frames that come late by an audio block or a slow selection do not shift the playout), interpolating
linearly between frames when it runs faster than the motion frame rate and holding the newest
frame when the next one is late (never extrapolating past it).

Every command still goes through the gate (its rate caps use the real time between sends), and
the thread runs the gate's watchdog: a frame loop that stops putting frames (``STALE_FRAMES``)
gets no more commands sent for it, so the gate's watchdog eases the head to neutral, as before. A gate fault or an exception in the thread is latched and raised in the
frame loop by ``check()``.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from nsa.live.ports import Gate
from nsa.live.timing import LatencyHistogram

log = logging.getLogger(__name__)

# The playout schedule follows the earliest frame arrival at once, and later arrivals by at most
# this fraction of a frame period per frame: a source clock up to 5 % slower than the host's (a
# file fed by a busy machine) is tracked, while one late frame moves the schedule by 0.8 ms.
ANCHOR_CREEP = 0.05
# No frame for this many frame periods: the frame loop has stalled. The thread stops sending (it
# only runs the watchdog), so the gate's watchdog sees no new target and eases the head to
# neutral, as it would with no output thread.
STALE_FRAMES = 3.0
# The GIL hand-off interval while the output thread runs: CPython's default 5 ms would let a
# busy synthesis thread hold the interpreter for most of an output period.
SWITCH_INTERVAL_S = 0.0005


class OutputStopped(RuntimeError):
    """The output thread stopped on an error (it is the ``__cause__``)."""


# The frame loop's niceness while the output thread runs (where allowed): the output thread
# needs the GIL for each command, and a frame loop descheduled while holding it delays the
# command by a scheduler slice of the competing processes.
FRAME_LOOP_NICE = -10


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


class MotionOutput:
    """``start()``, then ``put(k, q)`` for motion frame k (rad, ``gate.servo_names`` order),
    ``check()`` each frame, ``stop()`` at the end; ``stats()`` for the record.

    ``frame_period_s`` is the motion frame period (1/fps); ``delay_s`` is added to the fitted
    schedule, so a frame arriving up to that late is still interpolated towards on time.
    """

    def __init__(self, gate: Gate, rate_hz: float, frame_period_s: float, *, delay_s: float = 0.0,
                 realtime_priority: bool = True, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        if not rate_hz > 0:
            raise ValueError(f"output rate: expected > 0 Hz, got {rate_hz}")
        self.gate = gate
        self.period = 1.0 / float(rate_hz)
        self.frame_period = float(frame_period_s)
        self.delay = float(delay_s)
        self.realtime_priority = realtime_priority
        self.clock = clock
        self.sleep = sleep
        self._frames: deque[tuple[int, np.ndarray]] = deque(maxlen=8)
        self._anchor: float | None = None   # when frame 0 is due, fitted to the arrivals
        self._t_put = 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None
        self.sends = 0
        self.late_ticks = 0          # ticks that woke a whole period or more after their deadline
        self.held_ticks = 0          # sends with no newer frame to move towards
        self.idle_ticks = 0          # ticks with nothing to send (no frame yet, or the loop stalled)
        self.worst_late_s = 0.0
        self.granted_priority = False
        self._nice_before: int | None = None
        self.intervals = LatencyHistogram()
        self._t_last_send: float | None = None

    # -- frame loop side ---------------------------------------------------------------------
    def start(self) -> None:
        """Start ticking (the watchdog only, until the first frame arrives)."""
        if self.realtime_priority:
            self._nice_before = try_set_thread_nice(FRAME_LOOP_NICE)
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch, SWITCH_INTERVAL_S))
        self._thread = threading.Thread(target=self._run, name="nsa-output", daemon=True)
        self._thread.start()

    def put(self, k: int, q: np.ndarray) -> None:
        """Motion frame ``k`` (frames count up by one from 0 within a session)."""
        now = self.clock()
        with self._lock:
            self._frames.append((k, np.array(q, dtype=float)))
            a = now - k * self.frame_period
            self._anchor = a if self._anchor is None else \
                min(a, self._anchor + ANCHOR_CREEP * self.frame_period)
            self._t_put = now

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
            if self._nice_before is not None:   # called from the frame loop, as start() was
                try_set_thread_nice(self._nice_before)

    # -- output thread -------------------------------------------------------------------------
    def target(self, now: float) -> np.ndarray | None:
        """The pose due at ``now``: the frames interpolated on the fitted schedule; None when
        there is no frame yet or the newest is stale (nothing to send)."""
        with self._lock:
            if not self._frames or now - self._t_put > STALE_FRAMES * self.frame_period:
                return None
            assert self._anchor is not None
            f = (now - self._anchor - self.delay) / self.frame_period
            frames = list(self._frames)
        k_new, q_new = frames[-1]
        if f >= k_new:
            self.held_ticks += 1
            return q_new
        for (k0, q0), (k1, q1) in zip(frames, frames[1:]):
            if k0 <= f < k1:
                w = (f - k0) / (k1 - k0)
                return q0 + w * (q1 - q0)
        return frames[0][1]   # the schedule is behind every frame kept: the oldest one

    def _run(self) -> None:
        if self.realtime_priority:
            self.granted_priority = try_realtime_priority()
        deadline = self.clock()
        try:
            while not self._stop.is_set():
                now = self.clock()
                late = now - deadline
                self.worst_late_s = max(self.worst_late_s, late)
                if late >= self.period:
                    self.late_ticks += 1
                    deadline = now   # skip the missed deadlines instead of sending a burst to catch up
                q = self.target(now)
                if q is None:
                    self.idle_ticks += 1
                else:
                    self.gate.send_array(q)
                    if self._t_last_send is not None:
                        self.intervals.record(now - self._t_last_send)
                    self._t_last_send = now
                    self.sends += 1
                self.gate.tick()
                if self.gate.fault is not None:
                    return
                deadline += self.period
                wait = deadline - self.clock()
                if wait > 0:
                    self.sleep(wait)
        except BaseException as e:  # noqa: BLE001 - latched, raised in the frame loop by check()
            self.error = e

    def stats(self) -> dict[str, Any]:
        return {"rate_hz": 1.0 / self.period, "delay_ms": 1e3 * self.delay, "sends": self.sends,
                "late_ticks": self.late_ticks, "held_sends": self.held_ticks, "idle_ticks": self.idle_ticks,
                "worst_late_ms": 1e3 * self.worst_late_s, "realtime_priority": self.granted_priority,
                "frame_loop_nice": None if self._nice_before is None else FRAME_LOOP_NICE,
                "send_interval": self.intervals.to_dict()}
