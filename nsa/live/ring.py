"""A preallocated single-producer / single-consumer ring buffer for audio samples.

The producer is an audio callback (PortAudio's thread, or a file feeder using the same entry
point): ``write`` only copies into memory allocated up front and bumps counters — no
allocation, no lock, no printing, no I/O (python-sounddevice's callback rule). The consumer
thread reads with ``read_into``. Under CPython a single int store is atomic, and each index is
written by one side only, so no lock is needed: the producer publishes ``_write`` after the
copy, the consumer publishes ``_read`` after its copy.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


class RingBuffer:
    """Fixed-capacity float32 ring of mono samples with overflow accounting.

    A block that does not fit whole is dropped whole (counted in ``overflows`` and
    ``dropped_samples``): a partial block would splice two unrelated moments of audio together.
    """

    def __init__(self, capacity: int, *, clock: Callable[[], float] = time.perf_counter,
                 n_stamps: int = 256):
        if capacity < 1:
            raise ValueError(f"ring capacity: expected >= 1 sample, got {capacity}")
        self.capacity = int(capacity)
        self._buf = np.zeros(self.capacity, dtype=np.float32)
        # Arrival stamps of the last ``n_stamps`` blocks (end sample, clock time), for latency
        # measured from a block's arrival; preallocated like the samples.
        self._clock = clock
        self._stamp_end = np.full(n_stamps, -1, dtype=np.int64)
        self._stamp_time = np.zeros(n_stamps, dtype=np.float64)
        self._n_blocks = 0
        self._write = 0   # total samples ever written (producer-owned)
        self._read = 0    # total samples ever read (consumer-owned)
        self.overflows = 0
        self.dropped_samples = 0
        self.status_flags = 0   # callbacks that reported any PortAudio status flag
        self.input_overflows = 0   # ... of them, the device's own input buffer ran over

    # -- producer side (callback-safe) ---------------------------------------------------------
    def write(self, block: np.ndarray) -> bool:
        """Copy ``block`` (1-D, or (n, channels): channel 0 is taken) in; False if dropped."""
        if block.ndim == 2:
            block = block[:, 0]
        n = block.shape[0]
        w = self._write
        if n > self.capacity - (w - self._read):
            self.overflows += 1
            self.dropped_samples += n
            return False
        start = w % self.capacity
        first = min(n, self.capacity - start)
        self._buf[start:start + first] = block[:first]
        if first < n:
            self._buf[:n - first] = block[first:]
        self._write = w + n
        k = self._n_blocks % self._stamp_end.shape[0]
        self._stamp_end[k] = w + n
        self._stamp_time[k] = self._clock()
        self._n_blocks += 1
        return True

    def note_status(self, status: object) -> None:
        """Count a callback whose PortAudio status is set (input overflow and the like)."""
        if status:
            self.status_flags += 1
            if getattr(status, "input_overflow", False):
                self.input_overflows += 1

    # -- consumer side -------------------------------------------------------------------------
    @property
    def available(self) -> int:
        return self._write - self._read

    def read_into(self, out: np.ndarray) -> int:
        """Copy up to ``len(out)`` of the oldest samples into ``out``; returns how many."""
        r = self._read
        n = min(out.shape[0], self._write - r)
        start = r % self.capacity
        first = min(n, self.capacity - start)
        out[:first] = self._buf[start:start + first]
        if first < n:
            out[first:n] = self._buf[:n - first]
        self._read = r + n
        return n

    def arrival_time(self, sample: int) -> float:
        """Clock time at which sample number ``sample`` (counted from the start) was written;
        NaN if its block is older than the stamps kept."""
        after = self._stamp_end > sample
        if not after.any():
            return float("nan")
        return float(self._stamp_time[after].min())

    def stats(self) -> dict[str, int]:
        return {"capacity": self.capacity, "written": self._write, "read": self._read,
                "overflows": self.overflows, "dropped_samples": self.dropped_samples,
                "status_flags": self.status_flags, "input_overflows": self.input_overflows}
