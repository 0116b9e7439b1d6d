"""What each tick of the output's deadline loop did and when, to tell what made an interval
between goal writes long: a late wake-up (and whether the process was runnable meanwhile), a
state read that ran on, the collector, page faults.

``CycleTrace`` keeps one row per tick in an array allocated up front (a ring of ``capacity``
rows), so recording allocates nothing that lives on: the row's counters come from
``getrusage`` and ``/proc/self/schedstat`` (run delay: time runnable but not running), read on
every wake-up. ``summary()`` attributes every interval over ``LONG_S`` between the goal writes;
``save()`` writes the rows (``.npz``) for a benchmark to join with its bus-side time stamps.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
import resource
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

# Intervals between goal writes longer than this are attributed (issue 11's 35 ms target, with
# the 10 ms margin the bench reports as "> 25 ms").
LONG_S = 0.025
# A phase that took longer than this is the interval's cause (the interval less one period).
CAUSE_S = 0.008
KEPT = 64   # attributed intervals kept in the summary (the longest)

COLUMNS = ("deadline", "wake", "send0", "send1", "end", "sent", "gc_s", "minflt", "majflt", "nivcsw",
           "run_delay_s", "cpu")


class _Counters:
    """Cumulative counters of this process read at each wake-up: collector time (gc callbacks),
    page faults and involuntary context switches (getrusage), run delay (schedstat)."""

    def __init__(self) -> None:
        self.gc_s = 0.0
        self._gc_t0 = 0.0
        try:
            self._sched: int | None = os.open(f"/proc/{os.getpid()}/schedstat", os.O_RDONLY)
        except OSError:
            self._sched = None
        try:   # which CPU the tick ran on (a vCPU the host deschedules stalls only its own)
            self.cpu: Callable[[], int] = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").sched_getcpu
        except (OSError, AttributeError):
            self.cpu = lambda: -1

    def on_gc(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._gc_t0 = time.perf_counter()
        else:
            self.gc_s += time.perf_counter() - self._gc_t0

    def run_delay_s(self) -> float:
        if self._sched is None:
            return math.nan
        return int(os.pread(self._sched, 64, 0).split()[1]) * 1e-9

    def close(self) -> None:
        if self._sched is not None:
            os.close(self._sched)
            self._sched = None


class CycleTrace:
    """``wake(deadline, t)``, ``send(t0, t1, marks)``, ``end(t)`` per tick; ``marks`` are the
    backend's phase times (``robot.dynamixel.backend.MARKS``), named by ``mark_names``."""

    def __init__(self, capacity: int = 1 << 16, mark_names: Sequence[str] = ()):
        self.mark_names = tuple(mark_names)
        self.cols = COLUMNS + self.mark_names
        self.rows = np.full((int(capacity), len(self.cols)), np.nan)
        self.n = 0
        self._c = _Counters()
        self._row = self.rows[0]
        gc.callbacks.append(self._c.on_gc)

    def wake(self, deadline: float, t: float) -> None:
        self._row = r = self.rows[self.n % len(self.rows)]
        r.fill(np.nan)
        ru = resource.getrusage(resource.RUSAGE_SELF)
        r[0], r[1], r[5] = deadline, t, 0.0
        r[6], r[7], r[8], r[9], r[10] = self._c.gc_s, ru.ru_minflt, ru.ru_majflt, ru.ru_nivcsw, self._c.run_delay_s()
        r[11] = self._c.cpu()

    def send(self, t0: float, t1: float, marks: Sequence[float] | None) -> None:
        r = self._row
        r[2], r[3], r[5] = t0, t1, 1.0
        if marks is not None:
            r[len(COLUMNS):len(COLUMNS) + len(marks)] = marks

    def end(self, t: float) -> None:
        self._row[4] = t
        self.n += 1

    def close(self) -> None:
        if self._c.on_gc in gc.callbacks:
            gc.callbacks.remove(self._c.on_gc)
        self._c.close()

    def table(self) -> np.ndarray:
        """The rows recorded, oldest first."""
        if self.n <= len(self.rows):
            return self.rows[:self.n]
        i = self.n % len(self.rows)
        return np.concatenate([self.rows[i:], self.rows[:i]])

    def save(self, path: str) -> None:
        np.savez(path, rows=self.table(), columns=np.array(self.cols))

    def summary(self, period_s: float) -> dict[str, Any]:
        """Every interval over ``LONG_S`` between consecutive goal writes (handed to the port),
        with what took the time, and the count per cause."""
        return attribute(self.table(), self.cols, period_s)


def attribute(rows: np.ndarray, cols: Sequence[str], period_s: float) -> dict[str, Any]:
    c = {name: i for i, name in enumerate(cols)}
    idx = np.flatnonzero(rows[:, c["sent"]] == 1.0)
    if len(idx) < 2:
        return {"long_s": LONG_S, "intervals": 0, "long": [], "causes": {}}
    sent = rows[idx]
    t_write = sent[:, c["write0"]] if "write0" in c else sent[:, c["send0"]]
    t_write = np.where(np.isfinite(t_write), t_write, sent[:, c["send0"]])
    iv = np.diff(t_write)
    long_rows: list[dict[str, Any]] = []
    for i in np.flatnonzero(iv > LONG_S):
        a, b = sent[i], sent[i + 1]
        reads = {}
        for k in ("position", "temperature", "probe"):
            if f"{k}0" in c and np.isfinite(a[c[f"{k}0"]]) and np.isfinite(a[c[f"{k}1"]]):
                reads[k] = float(a[c[f"{k}1"]] - a[c[f"{k}0"]])
        state = {k: int(a[c[k]]) for k in ("position", "temperature") if k in c and np.isfinite(a[c[k]])}
        io_ms = 1e3 * float(a[c["io_max"]]) if "io_max" in c and np.isfinite(a[c["io_max"]]) else 0.0
        row = {"at_monotonic_s": float(t_write[i]), "ms": 1e3 * float(iv[i]),
               "late_wake_ms": 1e3 * float(b[c["wake"]] - b[c["deadline"]]),
               "reads_ms": {k: round(1e3 * v, 2) for k, v in reads.items()}, "read_state": state,
               "tick_ms": 1e3 * float(a[c["end"]] - a[c["wake"]]),
               "idle_ticks_between": int(idx[i + 1] - idx[i] - 1),
               "run_delay_ms": 1e3 * float(b[c["run_delay_s"]] - a[c["run_delay_s"]]),
               "gc_ms": 1e3 * float(b[c["gc_s"]] - a[c["gc_s"]]),
               "majflt": int(b[c["majflt"]] - a[c["majflt"]]), "minflt": int(b[c["minflt"]] - a[c["minflt"]]),
               "involuntary_switches": int(b[c["nivcsw"]] - a[c["nivcsw"]]),
               "cpus": sorted({int(a[c["cpu"]]), int(b[c["cpu"]])}), "port_call_max_ms": io_ms,
               "waiting_for_bytes_ms": 1e3 * float(a[c["io_wait"]]) if "io_wait" in c else math.nan}
        row["cause"] = _cause(row, 1e3 * sum(reads.values()), period_s)
        long_rows.append(row)
    causes: dict[str, int] = {}
    for r in long_rows:
        causes[r["cause"]] = causes.get(r["cause"], 0) + 1
    long_rows.sort(key=lambda r: -r["ms"])
    return {"long_s": LONG_S, "intervals": int(len(iv)), "max_ms": 1e3 * float(iv.max()),
            "p99_ms": 1e3 * float(np.percentile(iv, 99)), "causes": causes, "long": long_rows[:KEPT]}


def _cause(r: dict[str, Any], reads_ms: float, period_s: float) -> str:
    """The phase that took the time: the first tick's state reads, the rest of that tick, the
    second tick's wake-up, or ticks with nothing to send between them; a phase that is not a
    read is split by what the counters saw in it."""
    lost = r["ms"] - 1e3 * period_s
    if r["run_delay_ms"] > 0.5 * lost:
        return "scheduling delay (runnable, not run)"
    if r["port_call_max_ms"] > 0.5 * lost:
        # one read or write call into the serial port took the time: blocked in the kernel's
        # tty layer (the flush worker that hands bytes over holds the port's buffer)
        return "blocked in the tty layer"
    phases = {"read": reads_ms, "tick": r["tick_ms"] - reads_ms, "wake": r["late_wake_ms"]}
    phase = max(phases, key=phases.get)   # type: ignore[arg-type]
    if r["idle_ticks_between"] > 0 and phases[phase] < 1e3 * CAUSE_S:
        return "no frame to send"
    if phase == "read":
        return "state read (a reply timed out)" if 2 in r["read_state"].values() else "state read (slow replies)"
    if r["gc_ms"] > 1e3 * CAUSE_S / 2:
        return "garbage collector"
    if r["majflt"] > 0:
        return "page fault"
    # neither runnable-delayed nor busy in a read: the process ran late or its timer fired late
    # because the vCPU itself was not running (steal)
    return f"host stall ({'late wake-up' if phase == 'wake' else 'mid-tick'})"
