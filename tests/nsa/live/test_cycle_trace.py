"""The output's tick trace (nsa.live.cycle_trace): each interval over 25 ms between goal writes
is put down to the phase that took the time, from the rows the deadline loop records."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nsa.live.cycle_trace import LONG_S, CycleTrace, attribute
from nsa.live.output import DeadlineSender, PlayoutSchedule

MARKS = ("write0", "write1", "position0", "position1", "position", "temperature0", "temperature1",
         "temperature", "probe0", "probe1", "io_max", "writes", "io_wait")
P = 0.01   # tick period


def _tick(tr: CycleTrace, t: float, gc_total: float, delay_total: float, *, late=0.0, read_s=0.0,
          read_state=0.0, sent=True, io_s=0.0) -> None:
    tr.wake(t, t + late)
    r = tr._row
    r[6], r[10], r[8] = gc_total, delay_total, 0.0   # the cumulative counters, set by hand
    if sent:
        w = t + late + 0.0003
        marks = [w, w + 0.0005, w + 0.0006, w + 0.0006 + read_s, read_state] + [math.nan] * 5 + [io_s, math.nan, math.nan]
        tr.send(t + late, w + 0.0006 + read_s, marks)
    tr.end(t + late + 0.001 + read_s)


def _rows(events: dict[int, dict]) -> tuple[np.ndarray, tuple[str, ...]]:
    """20 ticks P apart; ``events`` change tick k (a slow read, a late wake-up and what the
    counters saw meanwhile, nothing to send)."""
    tr = CycleTrace(capacity=64, mark_names=MARKS)
    try:
        gc_total = delay_total = 0.0
        for k in range(20):
            ev = dict(events.get(k, {}))
            gc_total += ev.pop("gc_s", 0.0)
            delay_total += ev.pop("run_delay", 0.0)
            _tick(tr, k * P, gc_total, delay_total, **ev)
        return tr.table().copy(), tr.cols
    finally:
        tr.close()


@pytest.mark.parametrize("event, cause", [
    # (the next tick wakes when the read is over)
    ({5: {"read_s": 0.030, "read_state": 2.0}, 6: {"late": 0.022}}, "state read (a reply timed out)"),
    ({5: {"read_s": 0.030}, 6: {"late": 0.022}}, "state read (slow replies)"),
    ({5: {"read_s": 0.030, "io_s": 0.028}, 6: {"late": 0.022}}, "blocked in the tty layer"),
    ({6: {"late": 0.030, "run_delay": 0.029}}, "scheduling delay (runnable, not run)"),
    ({6: {"late": 0.030}}, "host stall (late wake-up)"),
    ({6: {"late": 0.030, "gc_s": 0.028}}, "garbage collector"),
    ({6: {"sent": False}, 7: {"sent": False}, 8: {"sent": False}}, "no frame to send"),
    # a slow tick, then one with nothing to send: the slow tick is the cause
    ({5: {"read_s": 0.030}, 6: {"late": 0.022, "sent": False}, 7: {"late": 0.015}}, "state read (slow replies)"),
])
def test_each_long_interval_gets_the_phase_that_took_the_time(event, cause) -> None:
    rows, cols = _rows(event)
    s = attribute(rows, cols, P)
    assert len(s["long"]) == 1, s
    assert s["long"][0]["cause"] == cause
    assert s["long"][0]["ms"] > 1e3 * LONG_S
    assert s["causes"] == {cause: 1}


def test_no_long_interval_when_every_tick_is_on_time() -> None:
    rows, cols = _rows({})
    s = attribute(rows, cols, P)
    assert s["long"] == [] and s["max_ms"] == pytest.approx(1e3 * P)


class _Gate:
    """A gate whose writes take no time; records when each send came and the read deadline."""

    def __init__(self, clock):
        self.clock, self.fault, self.sends, self.deadlines = clock, None, [], []

    def set_read_deadline(self, t):
        self.deadlines.append((self.clock(), t))

    def send_array(self, q):
        self.sends.append(self.clock())
        return q

    def tick(self):
        return {}


def test_the_sender_gives_each_send_a_read_deadline_before_the_next_tick() -> None:
    t = [0.0]
    clock = lambda: t[0]  # noqa: E731

    def sleep(dt):
        t[0] += dt

    gate = _Gate(clock)
    sched = PlayoutSchedule(1 / 60)
    sender = DeadlineSender(gate, 100.0, sched, clock=clock, sleep=sleep)
    n = [0]

    def poll():
        sched.put(n[0], np.zeros(3), t[0])
        n[0] += 1
        return n[0] < 20

    sender.run(poll)
    assert len(gate.deadlines) == len(gate.sends) > 10
    for (now, dl), nxt in zip(gate.deadlines, gate.sends[1:]):
        assert now < dl < nxt   # the reads after a send end before the next send is due
