"""Trajectory planning within servo caps: always feasible, closest to the target, peaks on time."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nsa.motion.plan import Caps, CausalPlanner, enforce, plan_offline

DT = 1 / 60
CAPS = Caps.of([2.0, 4.0, 6.0], [20.0, 150.0, 300.0], [-0.35, 0.0, -0.2], [0.35, 0.45, 0.5])


def _feasible(x: np.ndarray, caps: Caps, tol: float = 1e-9) -> bool:
    v = np.diff(x, axis=0) / DT
    a = np.diff(x, n=2, axis=0) / DT ** 2
    return bool((np.abs(v) <= caps.max_speed * (1 + tol)).all()
                and (np.abs(a) <= caps.max_accel * (1 + tol)).all()
                and (x >= caps.lo - tol).all() and (x <= caps.hi + tol).all())


@settings(max_examples=40, deadline=None)
@given(arrays(np.float64, (90, 3), elements=st.floats(-1.0, 1.0)), st.sampled_from([0.5, 1.0]))
def test_offline_plan_is_always_within_the_caps(q, margin) -> None:
    x = plan_offline(q, CAPS, DT, margin=margin)
    c = CAPS.scaled(margin)
    assert x.shape == q.shape and _feasible(x, c), (np.abs(np.diff(x, axis=0) / DT).max(0) / c.max_speed,
                                                    np.abs(np.diff(x, n=2, axis=0) / DT ** 2).max(0) / c.max_accel)


def test_enforce_is_a_no_op_on_a_feasible_trajectory() -> None:
    t = np.arange(120) * DT
    x = 0.1 * np.sin(2 * np.pi * 0.5 * t)[:, None] * np.ones(3) + [0.0, 0.2, 0.0]
    assert np.allclose(enforce(x, CAPS, DT), x)


def test_a_peak_the_servo_cannot_reach_is_shaved_not_delayed() -> None:
    """A fast jaw/neck jerk (a sneeze): the planned peak stays on the target's frame (±1), where a
    rate limiter lands late; a target already inside the caps is left alone."""
    t = np.arange(180)
    bump = np.exp(-0.5 * ((t - 90) / 3.0) ** 2)
    q = np.stack([0.3 * bump, 0.4 * bump, 0.02 * np.sin(2 * np.pi * t / 90)], axis=1)
    x = plan_offline(q, CAPS, DT)
    assert _feasible(x, CAPS.scaled(0.5))
    for j in (0, 1):
        assert abs(int(np.argmax(x[:, j])) - 90) <= 1
        assert x[:, j].max() < q[:, j].max()  # infeasible: shaved
        limited = enforce(q, CAPS.scaled(0.5), DT)  # what a causal rate limiter makes of it
        assert int(np.argmax(limited[:, j])) - 90 >= 3
    assert np.abs(x[:, 2] - q[:, 2]).max() < 1e-3  # feasible: unchanged


def test_causal_planner_is_feasible_and_close_to_offline(rng) -> None:
    t = np.arange(240)
    q = np.stack([0.25 * np.sin(2 * np.pi * t / 70), 0.2 + 0.2 * np.sin(2 * np.pi * t / 14),
                  0.3 * (np.sin(2 * np.pi * t / 40) > 0)], axis=1) + rng.normal(0, 0.01, (240, 3))
    planner = CausalPlanner(CAPS, DT, lookahead=6)
    out = [y for y in (planner.push(r) for r in q) if y is not None]
    x = np.vstack([np.array(out), planner.flush()])
    assert x.shape == q.shape and _feasible(x, CAPS.scaled(0.5), tol=1e-6)
    off = plan_offline(q, CAPS, DT)
    assert np.sqrt(np.mean((x - q) ** 2)) < 1.5 * np.sqrt(np.mean((off - q) ** 2)) + 1e-3


def test_plan_leaves_the_start_pose_within_the_caps() -> None:
    """A clip whose first target is far from the rest pose: the plan starts at rest, at rest."""
    q = np.tile([0.3, 0.4, 0.4], (60, 1))
    start = np.zeros(3)
    x = plan_offline(q, CAPS, DT, start=start)
    full = np.vstack([start, start, x])  # at rest before frame 0
    assert _feasible(full, CAPS.scaled(0.5), tol=1e-6)
    assert np.abs(x[-1] - q[-1]).max() < 1e-3  # and gets there
