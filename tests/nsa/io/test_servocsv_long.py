"""The servo CSV of a long replay is written a block of rows at a time (``ROWS_PER_WRITE``): the
same bytes as the whole text built at once, in memory bounded by the block (a ten-minute
replay's text was built whole: 22 MB traced per file)."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.io.servocsv import ROWS_PER_WRITE, write_servo_csv


def _whole_text(names: list[str], q: np.ndarray, fps: float) -> str:
    """The reference: every row formatted, then joined (the writer before blocks)."""
    t = np.arange(len(q)) / float(fps)
    lines = [",".join(("time_s", *names))]
    lines += [",".join(f"{v:.6f}" for v in row) for row in np.column_stack([t, q])]
    return "\n".join(lines) + "\n"


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), frames=st.sampled_from([0, 1, 7, ROWS_PER_WRITE - 1, ROWS_PER_WRITE,
                                                               ROWS_PER_WRITE + 1, 2 * ROWS_PER_WRITE + 3]),
       n=st.integers(1, 5), fps=st.sampled_from([60.0, 59.94, 100.0]))
def test_blocks_write_the_same_bytes(tmp_path_factory, seed, frames, n, fps) -> None:
    print(f"seed {seed}")
    rng = np.random.default_rng(seed)
    q = rng.normal(0, 1.5, size=(frames, n))
    q[rng.random(q.shape) < 0.02] = np.nan  # frames a latched fault did not send
    names = [f"servo_{i}" for i in range(n)]
    path = write_servo_csv(tmp_path_factory.mktemp("csv") / "servos.csv", names, q, fps)
    assert path.read_bytes() == _whole_text(names, q, fps).encode()


def test_a_ten_minute_file_is_written_in_a_fraction_of_its_size(tmp_path: Path) -> None:
    print("seed 2")
    q = np.random.default_rng(2).normal(size=(36000, 18))
    names = [f"s{i}" for i in range(18)]
    tracemalloc.start()
    try:
        path = write_servo_csv(tmp_path / "servos.csv", names, q, 60.0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    size = path.stat().st_size
    assert peak < 0.5 * size, f"peak {peak / 1e6:.1f} MB for a {size / 1e6:.1f} MB file"
    assert path.read_text().count("\n") == 36001
