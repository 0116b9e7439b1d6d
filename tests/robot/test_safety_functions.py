"""The pure safety functions, tested directly (LeRobot never tests its own; we do)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robot.safety import (RateCaps, clip_limits, constraint_matrix, limit_rate, project_constraints,
                          stopping_speed)


@pytest.mark.parametrize("lo,hi", [(-1, 1), (-1.0, 1.0), (np.array([-1, -1, -1]), np.array([1, 1, 1]))])
def test_clip_limits_accepts_int_and_float(lo, hi) -> None:
    safe, clipped = clip_limits([-3, 0.5, 2], lo, hi)
    np.testing.assert_allclose(safe, [-1.0, 0.5, 1.0], rtol=0, atol=0)
    assert clipped.tolist() == [True, False, True]
    assert safe.dtype == float


def test_clip_limits_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="lo <= hi"):
        clip_limits(0.0, 1, -1)
    with pytest.raises(ValueError, match="goal contains NaN"):
        clip_limits([0.0, float("nan")], -1, 1)


@given(d=st.floats(0, 5), a=st.floats(0.5, 500), dt=st.sampled_from([1 / 30, 1 / 60, 1 / 120]))
@settings(derandomize=True, max_examples=200, deadline=None)
def test_stopping_speed_is_the_exact_discrete_braking_bound(d: float, a: float, dt: float) -> None:
    def braking_distance(v: float) -> float:
        dist = 0.0
        while v > 0:
            dist += v * dt
            v -= a * dt
        return dist

    v = float(stopping_speed(d, a, dt))
    assert braking_distance(v) <= d + 1e-9
    # tight: a little faster cannot stop in time
    assert braking_distance(v * 1.001 + 1e-6) > d


@pytest.mark.parametrize("vmax,amax", [(2, 20), (2.0, 20.0)])
def test_limit_rate_velocity_and_acceleration_caps(vmax, amax) -> None:
    dt = 1 / 60
    caps = RateCaps(max_speed=vmax, max_accel=amax)
    # from rest, a far goal: the first step is bounded by the acceleration cap
    safe, clipped = limit_rate(10.0, 0.0, 0.0, dt, caps)
    assert safe == pytest.approx(amax * dt * dt, rel=1e-12)
    assert bool(clipped.acceleration) and not bool(clipped.velocity)
    # already at full speed: the step is exactly vmax*dt and the velocity cap binds
    safe, clipped = limit_rate(10.0, 0.0, vmax, dt, caps)
    assert safe == pytest.approx(vmax * dt, rel=1e-12)
    assert bool(clipped.velocity)
    # a near goal from rest within both caps is reached exactly, nothing clipped
    safe, clipped = limit_rate(0.001, 0.0, 0.0, dt, RateCaps(max_speed=vmax, max_accel=1e6))
    assert safe == pytest.approx(0.001) and not clipped.any()


def test_limit_rate_converges_to_a_goal_without_overshoot() -> None:
    dt, caps = 1 / 60, RateCaps(max_speed=2.0, max_accel=20.0)
    p, v, path = 0.0, 0.0, []
    for _ in range(300):
        s, _ = limit_rate(0.5, p, v, dt, caps)
        v, p = (float(s) - p) / dt, float(s)
        path.append(p)
    assert max(path) <= 0.5 + 1e-12
    assert path[-1] == pytest.approx(0.5, abs=1e-9)
    vel = np.diff([0.0, *path]) / dt
    assert np.all(np.abs(vel) <= 2.0 + 1e-9)
    assert np.all(np.abs(np.diff([0.0, *vel])) <= 20.0 * dt + 1e-9)


def test_limit_rate_brakes_before_a_joint_limit() -> None:
    # moving at full speed toward hi with a goal beyond it: stop inside the limit, accel respected
    dt, caps = 1 / 60, RateCaps(max_speed=2.0, max_accel=20.0, lo=-1.0, hi=0.3)
    p, v = 0.0, 2.0
    for _ in range(120):
        s, clipped = limit_rate(5.0, p, v, dt, caps)
        v_new = (float(s) - p) / dt
        assert abs(v_new - v) <= 20.0 * dt + 1e-9
        assert float(s) <= 0.3 + 1e-12
        p, v = float(s), v_new
    assert p == pytest.approx(0.3, abs=1e-3)


def test_limit_rate_rejects_bad_caps() -> None:
    with pytest.raises(ValueError, match="dt must be > 0"):
        limit_rate(1.0, 0.0, 0.0, 0.0, RateCaps(1, 1))
    with pytest.raises(ValueError, match="caps must be > 0"):
        limit_rate(1.0, 0.0, 0.0, 0.01, RateCaps(0, 1))


def test_constraint_matrix_follows_the_rig(rig) -> None:
    a, b = constraint_matrix(rig)
    names = rig.servo_names
    assert a.shape == (len(rig.constraints), len(names))
    lips = rig.constraints[0]
    for n, coef in lips.terms.items():
        assert a[0, names.index(n)] == coef
    assert b[0] == lips.min


def test_project_constraints_is_the_nearest_feasible_point() -> None:
    # lips: upper + lower >= -0.1 in the box [-0.2, 0.5]^2; compare with a brute-force grid
    a, b = np.array([[1.0, 1.0]]), np.array([-0.1])
    lo, hi = np.array([-0.2, -0.2]), np.array([0.5, 0.5])
    for y in ([-0.2, -0.2], [-0.2, 0.05], [-0.15, -0.19]):
        x, clipped = project_constraints(y, a, b, lo, hi)
        assert a[0] @ x >= b[0] - 1e-12
        grid = np.array([(u, w) for u, w in itertools.product(np.linspace(-0.2, 0.5, 701), repeat=2)
                         if u + w >= -0.1 - 1e-12])
        best = grid[np.argmin(np.sum((grid - y) ** 2, axis=1))]
        assert np.linalg.norm(x - y) <= np.linalg.norm(best - y) + 1e-9
        assert clipped.any() == bool(sum(y) < -0.1)


def test_project_constraints_keeps_feasible_points_and_handles_infeasible_boxes() -> None:
    a, b = np.array([[1.0, 1.0]]), np.array([-0.1])
    x, clipped = project_constraints([0.1, 0.2], a, b, -1, 1)
    np.testing.assert_array_equal(x, [0.1, 0.2])
    assert not clipped.any()
    # the box cannot reach the half-space: the closest corner
    x, _ = project_constraints([-0.5, -0.5], a, b, [-0.5, -0.5], [-0.4, -0.4])
    np.testing.assert_allclose(x, [-0.4, -0.4], rtol=0, atol=1e-12)


def test_project_constraints_with_several_constraints() -> None:
    a = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, -1.0]])
    b = np.array([0.0, 0.2])
    x, _ = project_constraints([-1.0, -1.0, 1.0], a, b, -2, 2)
    assert np.all(a @ x >= b - 1e-9)
