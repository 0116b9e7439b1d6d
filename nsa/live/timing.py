"""Pacing, clocks and latency accounting for the live loop.

``FrameClock`` is simulated time that moves one motion frame per sent frame (for audio read
faster than real time). ``CycleTimer`` paces a loop at a fixed period and counts overruns
(LeRobot's ``precise_sleep`` idea: sleep coarsely, then spin the last fraction of a millisecond,
because ``time.sleep`` can oversleep by a scheduler tick). ``LatencyHistogram`` records
durations into preallocated log-spaced bins, so a ten-minute session costs no memory growth.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

import numpy as np


class FrameClock:
    """Simulated time that advances one motion frame per ``advance()``: give it to the gate
    (and the backend) when audio is fed faster than real time, so rate caps act per frame."""

    def __init__(self, fps: float):
        self.dt = 1.0 / fps
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float | None = None) -> None:
        self.t += self.dt if dt is None else dt


class CycleTimer:
    """Fixed-period pacing: ``wait()`` returns at the next tick; a missed tick is an overrun.

    After an overrun the schedule is re-anchored at now (no burst of catch-up cycles, which
    would send the servos a volley of stale targets). ``clock`` and ``sleep`` are injectable
    for tests and for a simulated clock (pass ``spin_s=0`` with a clock that only ``sleep``
    advances).
    """

    def __init__(self, period_s: float, *, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep, spin_s: float = 0.0005):
        if not period_s > 0:
            raise ValueError(f"cycle period: expected > 0 s, got {period_s}")
        self.period_s = float(period_s)
        self._clock = clock
        self._sleep = sleep
        self._spin_s = spin_s
        self._next: float | None = None
        self.cycles = 0
        self.overruns = 0
        self.worst_late_s = 0.0

    def start(self) -> None:
        self._next = self._clock() + self.period_s
        self.cycles = self.overruns = 0
        self.worst_late_s = 0.0

    def wait(self) -> bool:
        """Block until the next tick; True if on time, False (and counted) if it was missed."""
        if self._next is None:
            self.start()
        now = self._clock()
        self.cycles += 1
        assert self._next is not None
        late = now - self._next
        if late > 0:
            self.overruns += 1
            self.worst_late_s = max(self.worst_late_s, late)
            self._next = now + self.period_s
            return False
        remaining = self._next - now
        if remaining > self._spin_s:
            self._sleep(remaining - self._spin_s)
        while self._spin_s and self._clock() < self._next:
            pass
        self._next += self.period_s
        return True

    @property
    def overrun_fraction(self) -> float:
        return self.overruns / self.cycles if self.cycles else 0.0

    def stats(self) -> dict[str, float]:
        return {"period_ms": self.period_s * 1e3, "cycles": self.cycles, "overruns": self.overruns,
                "overrun_fraction": self.overrun_fraction, "worst_late_ms": self.worst_late_s * 1e3}


class LatencyHistogram:
    """Durations in log-spaced bins from 1 µs to 10 s (about 2.3 % wide each)."""

    def __init__(self, lo_s: float = 1e-6, hi_s: float = 10.0, n_bins: int = 700):
        self._edges = np.geomspace(lo_s, hi_s, n_bins + 1)
        self._counts = np.zeros(n_bins + 2, dtype=np.int64)  # [under, bins..., over]
        self.count = 0
        self.total_s = 0.0
        self.max_s = 0.0

    def record(self, seconds: float) -> None:
        i = int(np.searchsorted(self._edges, seconds, side="right"))
        self._counts[i] += 1
        self.count += 1
        self.total_s += seconds
        if seconds > self.max_s:
            self.max_s = seconds

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (0..100), as the upper edge of the bin holding it."""
        if self.count == 0:
            return float("nan")
        rank = int(np.ceil(q / 100.0 * self.count))
        i = int(np.searchsorted(np.cumsum(self._counts), max(rank, 1)))
        if i == 0:
            return float(self._edges[0])
        if i > len(self._edges) - 1:
            return self.max_s
        return float(min(self._edges[i], self.max_s))

    def summary_ms(self) -> dict[str, float]:
        mean = self.total_s / self.count if self.count else float("nan")
        return {"count": self.count, "mean_ms": mean * 1e3, "p50_ms": self.percentile(50) * 1e3,
                "p95_ms": self.percentile(95) * 1e3, "p99_ms": self.percentile(99) * 1e3,
                "max_ms": self.max_s * 1e3}

    def to_dict(self) -> dict[str, object]:
        nz = np.nonzero(self._counts)[0].tolist()
        return {**self.summary_ms(),
                "bins_ms": {f"{self._bin_hi(i) * 1e3:.4g}": int(self._counts[i]) for i in nz}}

    def _bin_hi(self, i: int) -> float:
        return float(self._edges[min(i, len(self._edges) - 1)]) if i > 0 else float(self._edges[0])


class StageTimes:
    """One ``LatencyHistogram`` per named pipeline stage, created up front."""

    def __init__(self, stages: Iterable[str]):
        self.hist = {s: LatencyHistogram() for s in stages}

    def record(self, stage: str, seconds: float) -> None:
        self.hist[stage].record(seconds)

    def to_dict(self) -> dict[str, object]:
        return {s: h.to_dict() for s, h in self.hist.items()}
