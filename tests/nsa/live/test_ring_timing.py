"""Ring buffer (no loss below capacity, overflow counted) and the cycle timer / histograms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from nsa.live.ring import RingBuffer
from nsa.live.sources import ArraySource, SourceLostError
from nsa.live.timing import CycleTimer, LatencyHistogram


@settings(derandomize=True, max_examples=60, deadline=None)
@given(blocks=st.lists(st.integers(1, 300), min_size=1, max_size=40),
       reads=st.lists(st.integers(1, 400), min_size=1, max_size=40),
       capacity=st.integers(300, 1000))
def test_no_loss_below_capacity(blocks: list[int], reads: list[int], capacity: int) -> None:
    """Interleaved writes and reads: whatever fits comes out in order, bit for bit."""
    ring = RingBuffer(capacity)
    sent, got = [], []
    counter = 0
    for i, n in enumerate(blocks):
        block = np.arange(counter, counter + n, dtype=np.float32)
        counter += n
        free = ring.capacity - ring.available
        ok = ring.write(block)
        assert ok == (n <= free)
        if ok:
            sent.append(block)
        out = np.empty(reads[i % len(reads)], dtype=np.float32)
        k = ring.read_into(out)
        got.append(out[:k].copy())
    while ring.available:
        out = np.empty(97, dtype=np.float32)
        got.append(out[:ring.read_into(out)].copy())
    np.testing.assert_array_equal(np.concatenate(got), np.concatenate(sent) if sent else np.empty(0))
    assert ring.dropped_samples == sum(blocks) - sum(len(b) for b in sent)


def test_overflow_counted_and_block_dropped_whole() -> None:
    ring = RingBuffer(100)
    assert ring.write(np.ones(60, np.float32))
    assert not ring.write(np.full(60, 2.0, np.float32))     # does not fit: dropped whole
    assert ring.overflows == 1 and ring.dropped_samples == 60
    out = np.empty(100, np.float32)
    assert ring.read_into(out) == 60 and np.all(out[:60] == 1.0)
    ring.note_status(None)
    ring.note_status("input overflow")
    assert ring.status_flags == 1


def test_two_channel_block_takes_first_channel() -> None:
    ring = RingBuffer(10)
    ring.write(np.stack([np.arange(4.0), -np.arange(4.0)], axis=1).astype(np.float32))
    out = np.empty(4, np.float32)
    ring.read_into(out)
    np.testing.assert_array_equal(out, np.arange(4.0))


def test_write_allocates_nothing() -> None:
    """The callback path must not allocate arrays: tracemalloc sees no numpy growth."""
    import tracemalloc

    ring = RingBuffer(4096)
    block = np.ones((256, 1), np.float32)
    out = np.empty(256, np.float32)
    ring.write(block)
    ring.read_into(out)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for _ in range(200):
        ring.write(block)
        ring.read_into(out)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 4096, f"ring write/read grew memory by {grown} bytes over 200 blocks"


def test_array_source_fast_feeds_everything_without_overflow(rng: np.random.Generator) -> None:
    sig = rng.standard_normal(48000).astype(np.float32)
    src = ArraySource(sig, 48000, blocksize=256, ring_seconds=0.1)
    src.start()
    got = []
    buf = np.empty(800, np.float32)
    while not src.finished:
        got.append(buf[:src.read_into(buf)].copy())
    src.stop()
    np.testing.assert_array_equal(np.concatenate(got), sig)
    assert src.ring.overflows == 0


def test_array_source_lost_device_raises() -> None:
    src = ArraySource(np.zeros(4800, np.float32), 48000, lose_after_s=0.05)
    buf = np.empty(800, np.float32)
    with pytest.raises(SourceLostError, match="lost after 0.05 s"):
        for _ in range(20):
            src.read_into(buf)
            src.check()


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt + 1e-4   # sleep oversleeps a little, as on a real scheduler


def test_cycle_timer_paces_and_counts_overruns() -> None:
    clk = FakeClock()
    timer = CycleTimer(0.01, clock=clk, sleep=clk.sleep, spin_s=0.0)
    timer.start()
    for _ in range(10):
        clk.t += 0.002          # work well inside the period
        assert timer.wait()
    assert timer.overruns == 0
    assert clk.t == pytest.approx(0.1, abs=2e-3)
    clk.t += 0.05               # one long stall
    assert not timer.wait()
    assert timer.overruns == 1 and timer.worst_late_s == pytest.approx(0.05 - 0.0, abs=0.011)
    # re-anchored: the next cycle is on time again, not a burst of catch-up cycles
    clk.t += 0.002
    assert timer.wait()
    assert timer.overruns == 1 and timer.cycles == 12


def test_latency_histogram_percentiles_close_to_numpy(rng: np.random.Generator) -> None:
    x = rng.lognormal(mean=np.log(2e-3), sigma=0.6, size=5000)
    h = LatencyHistogram()
    for v in x:
        h.record(float(v))
    for q in (50, 95, 99):
        assert h.percentile(q) == pytest.approx(np.percentile(x, q), rel=0.03)
    s = h.summary_ms()
    assert s["count"] == 5000 and s["max_ms"] == pytest.approx(x.max() * 1e3, rel=1e-9)


def test_arrival_stamps_name_the_block_that_carried_a_sample() -> None:
    t = [0.0]
    ring = RingBuffer(1000, clock=lambda: t[0])
    for k in range(5):
        t[0] = 10.0 + k
        ring.write(np.zeros(100, np.float32))      # block k holds samples 100k .. 100k+99
    assert ring.arrival_time(0) == 10.0
    assert ring.arrival_time(250) == 12.0
    assert ring.arrival_time(499) == 14.0
    assert np.isnan(ring.arrival_time(500))
