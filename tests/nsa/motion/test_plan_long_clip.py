"""The offline planner on a long clip: its banded Gram matrix is built on the band, not read off
T x T matrices (T² memory, T³ time: 6.4 GB and 5.5 min for a 3.5-minute `nsa replay`, out of
memory for ten minutes), and it is the dense product's exactly at the planner's own weight."""

from __future__ import annotations

import tracemalloc

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.motion.plan import Caps, _difference_gram, _project, plan_offline


def _dense(T: int, w1: float, w2: float) -> np.ndarray:
    """The reference: I + w1 D1ᵀD1 + w2 D2ᵀD2 as full matrices, its upper band (3, T)."""
    full = np.eye(T)
    if T > 1:
        D1 = np.diff(np.eye(T), axis=0)
        full += w1 * D1.T @ D1
    if T > 2:
        D2 = np.diff(np.eye(T), n=2, axis=0)
        full += w2 * D2.T @ D2
    ab = np.zeros((3, T))
    for k in range(3):
        ab[2 - k, k:] = np.diagonal(full, k)
    return ab


def test_the_band_is_the_dense_products_exactly_at_the_planners_weight() -> None:
    for T in range(1, 80):
        assert np.array_equal(_difference_gram(T, 10.0, 10.0), _dense(T, 10.0, 10.0)), T


@settings(max_examples=100, deadline=None)
@given(T=st.integers(1, 60), w1=st.floats(0.0, 1e3), w2=st.floats(0.0, 1e3))
def test_the_band_matches_the_dense_product_for_any_weights(T, w1, w2) -> None:
    np.testing.assert_allclose(_difference_gram(T, w1, w2), _dense(T, w1, w2), rtol=1e-12, atol=1e-9)


def test_a_long_plan_needs_memory_in_proportion_to_its_length() -> None:
    """3000 frames (50 s at 60 fps): the dense build held 72 MB matrices; the band needs 72 kB."""
    rng = np.random.default_rng(7)
    print("seed 7")
    T, n = 3000, 2
    q = np.cumsum(rng.normal(0, 0.02, size=(T, n)), axis=0)
    caps = Caps.of([2.0, 3.0], [20.0, 30.0], [-1.0, -1.0], [1.0, 1.0])
    tracemalloc.start()
    try:
        plan = plan_offline(q, caps, 1 / 60, start=np.zeros(n), iterations=5)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert plan.shape == (T, n) and np.isfinite(plan).all()
    assert peak < 16e6, f"peak {peak / 1e6:.0f} MB for {T} frames"


def _caps(rng: np.random.Generator, n: int) -> Caps:
    lo = rng.uniform(-1.5, -0.2, n)
    return Caps.of(rng.uniform(0.5, 5.0, n), rng.uniform(5.0, 60.0, n), lo, lo + rng.uniform(0.4, 3.0, n))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), T=st.integers(1, 200), n=st.integers(1, 6), k=st.integers(1, 6),
       pinned=st.booleans(), moving=st.booleans())
def test_servos_planned_a_few_at_a_time_get_the_same_plan_bit_for_bit(seed, T, n, k, pinned, moving) -> None:
    """The problem is separable by servo: solved ``k`` at a time (plan_offline on a long clip:
    one), all together (the live planner's windows) or each servo as a rig of its own, every
    number is the same."""
    print(f"seed {seed}")
    rng = np.random.default_rng(seed)
    q = np.cumsum(rng.normal(0, 0.05, size=(T, n)), axis=0) + rng.normal(0, 0.3, size=n)
    caps = _caps(rng, n)
    x0 = np.clip(rng.normal(0, 0.2, n), caps.lo, caps.hi) if pinned else None
    v0 = rng.normal(0, 0.5, n) if pinned and moving else None
    whole = _project(q, caps, 1 / 60, x0, v0, 30)
    np.testing.assert_array_equal(_project(q, caps, 1 / 60, x0, v0, 30, columns=k), whole)
    start = x0 if pinned else None
    plan = plan_offline(q, caps, 1 / 60, start=start, iterations=30)
    np.testing.assert_array_equal(plan_offline(q, caps, 1 / 60, start=start, iterations=30, block=1), plan)
    for j in range(n):  # each servo planned as a rig of its own
        one = Caps(caps.max_speed[[j]], caps.max_accel[[j]], caps.lo[[j]], caps.hi[[j]])
        alone = plan_offline(q[:, [j]], one, 1 / 60, start=None if start is None else start[[j]], iterations=30)
        np.testing.assert_array_equal(alone, plan[:, [j]])


def test_a_long_plans_working_arrays_are_one_servo_wide() -> None:
    """3000 frames of 18 servos past ``block``: the ADMM's dozen working arrays are one servo
    column each, so the plan's traced peak is a few times its output (all servos at once, the
    code before: 20 times)."""
    rng = np.random.default_rng(5)
    print("seed 5")
    T, n = 3000, 18
    q = np.cumsum(rng.normal(0, 0.02, size=(T, n)), axis=0)
    caps = Caps.of(np.full(n, 2.0), np.full(n, 20.0), -np.ones(n), np.ones(n))
    tracemalloc.start()
    try:
        plan = plan_offline(q, caps, 1 / 60, start=np.zeros(n), iterations=2, block=T)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert plan.shape == (T, n)
    assert peak < 8 * q.nbytes, f"peak {peak / q.nbytes:.1f} x the output"
