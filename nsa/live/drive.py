"""Driving the gate: the one way a frame is sent (live, replay and simulated playback all use it),
and a whole trajectory played frame by frame.

A frame is written through ``Gate.send_array`` (limits, constraints, rate caps), then the
gate's watchdog runs, then the frame clock (simulated time, when there is one) moves on one
frame, so the gate's caps act per frame whether the loop runs in real time or faster.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from nsa.live.output import FrameLoopPriority
from nsa.live.ports import Gate
from nsa.live.timing import CycleTimer, FrameClock


def send_frame(gate: Gate, q: np.ndarray, frame_clock: FrameClock | None = None) -> np.ndarray:
    """Send ``q`` (rad, ``gate.servo_names`` order) and run the watchdog; returns what was
    written (NaN everywhere when a latched fault sent nothing)."""
    sent = gate.send_array(q)
    gate.tick()
    if frame_clock is not None:
        frame_clock.advance()
    return sent


@dataclass(frozen=True)
class Playout:
    """What ``play_frames`` sent: ``sent`` (frames, n) rad, and why it stopped (None: every
    frame was played; "interrupted": Ctrl-C; "backend fault: ...")."""
    sent: np.ndarray
    stop_reason: str | None

    @property
    def frames(self) -> int:
        return len(self.sent)


def play_frames(gate: Gate, q: np.ndarray, *, timer: CycleTimer | None = None,
                frame_clock: FrameClock | None = None, on_start: Callable[[], object] | None = None,
                after_frame: Callable[[int], object] | None = None) -> Playout:
    """Play ``q`` (T, n) through ``gate``, entered here so every exit leaves the safe state.

    ``timer`` paces one frame per period (None: as fast as the backend takes them); ``on_start``
    runs once torque is on (start the audio there); ``after_frame(k)`` after frame k was sent.
    A latched fault stops the playout; Ctrl-C stops it too (the gate is left safely first).

    A paced playout runs at the live frame loop's priority (``FrameLoopPriority``: SCHED_FIFO where
    allowed), connect and safe stop included: at normal priority beside two CPU hogs an
    ``nsa replay --backend dynamixel`` missed its servos' reply deadlines and stopped with "no status
    packet" / "no servo answers" in 11 of 17 runs on servos that had answered (0 of 8 at SCHED_FIFO).
    """
    prio = FrameLoopPriority() if timer is not None else None
    if prio is not None:
        prio.raise_()
    try:
        return _play(gate, np.asarray(q, dtype=float), timer, frame_clock, on_start, after_frame)
    finally:
        if prio is not None:
            prio.restore()


def _play(gate: Gate, q: np.ndarray, timer: CycleTimer | None, frame_clock: FrameClock | None,
          on_start: Callable[[], object] | None, after_frame: Callable[[int], object] | None) -> Playout:
    sent = np.full_like(q, np.nan)
    n_done, reason = 0, None
    with gate:
        if on_start is not None:
            on_start()
        if timer is not None:
            timer.start()
        try:
            for k in range(len(q)):
                sent[k] = send_frame(gate, q[k], frame_clock)
                n_done = k + 1
                if after_frame is not None:
                    after_frame(k)
                if gate.fault is not None:
                    reason = f"backend fault: {gate.fault.message}"
                    break
                if timer is not None:
                    timer.wait()
        except KeyboardInterrupt:
            reason = "interrupted"
    return Playout(sent[:n_done], reason)
