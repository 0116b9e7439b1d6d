"""Tests added by mutation testing of robot/safety.py (docs/results/safety_mutation.md): each one
fails on a mutant of the gate that the other tests let through, and names the mutant it kills."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot.config import load_rig
from robot.errors import RobotError, SafetyError, ServoFaultError
from robot.safety import RateCaps, SafetyGate, clip_limits, limit_rate, project_constraints
from robot.simulated import MockBackend
from tests.robot.conftest import ManualClock

RIG = load_rig()
NAMES = RIG.servo_names
NEUTRAL = np.array([s.neutral for s in RIG.servos])
DT = 1 / RIG.frame_rate


Clock = ManualClock  # the robot tests' manual clock (tests/robot/conftest.py)


def _gate(rig=RIG):
    clock = Clock()
    mock = MockBackend(rig, clock=clock)
    return SafetyGate(mock, rig, clock=clock, sleep=clock.sleep), mock, clock


def _with(rig=RIG, **safety):
    return dataclasses.replace(rig, safety=dataclasses.replace(rig.safety, **safety))


# --- project_constraints ---------------------------------------------------------------------
def _nearest_on_one_halfspace(y, a, b, lo, hi):
    """The projection of y onto {a.x >= b} in [lo, hi] from its optimality conditions: x =
    clip(y + lam*a) for the smallest lam >= 0 with a.x >= b (a.x is nondecreasing in lam), by
    bisection: an independent reference for the breakpoint walk in robot.safety."""
    f = lambda lam: a @ np.clip(y + lam * a, lo, hi)  # noqa: E731
    if f(0.0) >= b:
        return y
    lo_l, hi_l = 0.0, 1.0
    while f(hi_l) < b and hi_l < 1e9:  # b at the box's top may be out of reach by rounding
        hi_l *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo_l + hi_l)
        lo_l, hi_l = (mid, hi_l) if f(mid) < b else (lo_l, mid)
    return np.clip(y + hi_l * a, lo, hi)


_coef = st.floats(-2, 2).filter(lambda c: abs(c) > 0.05)


@st.composite
def _halfspace_in_box(draw):
    n = draw(st.integers(2, 5))
    lo = np.array(draw(st.lists(st.floats(-1, 0), min_size=n, max_size=n)))
    hi = lo + np.array(draw(st.lists(st.floats(0.05, 1.5), min_size=n, max_size=n)))
    y = lo + np.array(draw(st.lists(st.floats(0, 1), min_size=n, max_size=n))) * (hi - lo)
    a = np.array(draw(st.lists(_coef, min_size=n, max_size=n)))
    # b between a.y and the largest a.x the box allows: the constraint binds and is feasible
    top = float(np.sum(np.where(a > 0, a * hi, a * lo)))
    b = float(a @ y) + draw(st.floats(0, 0.999)) * (top - float(a @ y))
    return y, a, b, lo, hi


@given(case=_halfspace_in_box())
@settings(derandomize=True, max_examples=200, deadline=None)
def test_one_round_onto_one_constraint_is_the_exact_nearest_point(case) -> None:
    # Kills: deleting the breakpoint walk (`for lam in finite`) and not advancing along it
    # (`prev_lam, prev_f = lam, f_lam` deleted): both end feasible after enough rounds but not
    # on the nearest point, or not in the one round the docstring promises is exact.
    y, a, b, lo, hi = case
    ref = _nearest_on_one_halfspace(y, a, b, lo, hi)
    for rounds in (1, 50):
        x, clipped = project_constraints(y, a[None, :], np.array([b]), lo, hi, rounds=rounds)
        assert a @ x >= b - 1e-9
        assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
        np.testing.assert_allclose(x, ref, rtol=0, atol=1e-7)
        assert clipped.tolist() == (np.abs(x - y) > 1e-12).tolist()


@given(q=st.lists(st.floats(-3, 3), min_size=3, max_size=3), with_constraint=st.booleans())
@settings(derandomize=True, max_examples=100, deadline=None)
def test_projection_never_leaves_the_box_even_from_outside_it(q, with_constraint) -> None:
    # Kills: starting from q itself instead of q clipped into the box (`x = x0.copy()` deleted):
    # a feasible q outside the box was returned as it was, past the joint limits.
    lo, hi = np.array([-0.5, -0.2, -1.0]), np.array([0.5, 0.4, 0.1])
    a = np.array([[1.0, 1.0, 0.0]]) if with_constraint else np.zeros((0, 3))
    b = np.array([-0.3]) if with_constraint else np.zeros(0)
    x, clipped = project_constraints(q, a, b, lo, hi)
    assert np.all(x >= lo) and np.all(x <= hi), f"{x} left the box [{lo}, {hi}]"
    assert np.all(a @ x >= b - 1e-9)
    assert clipped.tolist() == (np.abs(x - np.array(q)) > 1e-12).tolist()


def test_default_rounds_reach_the_intersection_of_several_constraints() -> None:
    # Kills: the default `rounds=50` cut to 0 (no projection at all). Alternating projections
    # onto two crossing half-spaces need more than one round here.
    a = np.array([[1.0, 2.0], [2.0, 1.0]])
    b = np.array([1.0, 1.0])
    x, clipped = project_constraints([-0.5, -0.5], a, b, -1.0, 1.0)
    assert np.all(a @ x >= b - 1e-9) and clipped.all()


def test_rate_clipped_any_is_the_union_of_the_caps_that_bound() -> None:
    # Kills: RateClipped.any returning None (the old test's `not clipped.any()` passed on it).
    caps = RateCaps(max_speed=np.array([2.0, 2.0, 2.0]), max_accel=np.array([20.0, 20.0, 1e6]))
    _, clipped = limit_rate([10.0, 0.0, 0.001], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0], DT, caps)
    assert clipped.any().tolist() == [True, False, False]


# --- the gate's life cycle --------------------------------------------------------------------
@pytest.mark.parametrize("safe_state", ["torque_off", "neutral", "hold"])
def test_a_bus_that_does_not_answer_the_first_read_is_a_fault_not_a_crash(safe_state) -> None:
    # Kills: the start-up defaults deleted from __init__ (`_goal`, `_vel`, `torque_on`) and the
    # `states is None` branch of the seeding: with no pose to seed from, send, tick and the exit
    # raised AttributeError/TypeError instead of applying fault_policy.comm.
    rig = _with(safe_state=safe_state)
    gate, mock, clock = _gate(rig)
    mock.inject("comm", on="read", count=1)
    with gate:
        assert gate.mode == "fault" and gate.fault.kind == "comm"
        assert not gate.torque_on  # never switched on (kills `torque_on = True` in __init__)
        for _ in range(5):
            clock.t += DT
            sent = gate.send({"jaw": 0.4})
            gate.tick()
    assert gate.fault.action == RIG.safety.fault_policy["comm"] == "neutral"
    # neutral: the gate holds the head at neutral (the only pose it knows), never moves to 0.4
    assert sent and sent["jaw"] == pytest.approx(RIG.servo("jaw").neutral)
    assert mock.closed


def test_a_fault_at_start_with_safe_state_neutral_exits_cleanly_with_torque_never_on() -> None:
    # Kills: `torque_on = False` deleted from __init__ (the neutral exit read it: AttributeError).
    gate, mock, _ = _gate(_with(safe_state="neutral"))
    mock.inject("overload", "jaw")
    with gate:
        assert gate.mode == "fault" and not gate.torque_on
    assert not any(mock.torque.values()) and not mock.torque_log and mock.closed


def test_a_partial_frame_holds_the_other_servos_where_the_head_started() -> None:
    # Kills: the seeding not setting the goal from the measured pose (`_goal = clip(_last)`
    # deleted): a partial frame then pulled every servo it did not name toward neutral.
    gate, mock, clock = _gate()
    start = {n: float(np.clip(s.neutral + 0.3 * (s.max - s.neutral), s.min, s.max)) for n, s in
             zip(NAMES, RIG.servos)}
    mock.position.update(start)
    with gate:
        for _ in range(30):
            clock.t += DT
            sent = gate.send({"jaw": start["jaw"]})
    for n in NAMES:
        assert sent[n] == pytest.approx(start[n], abs=1e-9), n


@given(approach=st.integers(2, 6), gap=st.floats(0, 1))
@settings(derandomize=True, max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_after_clear_fault_motion_restarts_from_rest(approach, gap) -> None:
    # Kills: the seeding not zeroing the velocity (`_vel = zeros` deleted from _seed_from_state):
    # after clear_fault the first step used the speed from before the fault, past the
    # acceleration cap from a standing start.
    gate, mock, clock = _gate()
    jaw = RIG.servo("jaw")
    with gate:
        for _ in range(approach):  # the jaw opening at speed (it reaches its limit in 8 frames)
            clock.t += DT
            gate.send({"jaw": jaw.max})
        assert abs(gate._vel[NAMES.index("jaw")]) > 0.1
        mock.inject("input_voltage", "jaw", count=1)  # hold: latched, torque stays on
        clock.t += DT
        gate.send({"jaw": jaw.max})
        assert gate.mode == "fault" and gate.fault.action == "hold"
        mock.clear_faults()
        clock.t += gap * DT  # cleared within a frame: the gate's stall reset does not apply
        gate.clear_fault()
        before = mock.position["jaw"]
        clock.t += DT
        gate.send({"jaw": jaw.max})
        step = abs(mock.writes[-1].targets["jaw"] - before)
    assert step <= jaw.max_accel * DT * DT + 1e-12


def test_the_watchdog_runs_from_start_even_if_no_target_ever_arrives() -> None:
    # Kills: start() not arming the watchdog (`_t_target = clock()` deleted): a caller that
    # hung before its first frame left the gate running with no watchdog.
    gate, _, clock = _gate()
    with gate:
        clock.t += RIG.safety.watchdog_ms / 1000 + 0.01
        gate.tick()
        assert gate.stats.watchdog_trips == 1 and gate.mode == "watchdog"


def test_a_closed_gate_cannot_be_started_again() -> None:
    # Kills: start() losing its `mode == "closed"` refusal (it returned silently, the caller
    # believing the head was live).
    gate, _, _ = _gate()
    with gate:
        pass
    with pytest.raises(SafetyError, match="closed"):
        with gate:
            pass


def test_the_backend_surface_of_the_gate_keeps_the_safety() -> None:
    # Kills: each deleted line of the Backend-like surface (servo_names, connect, write_targets,
    # read_state, disable_torque's bookkeeping, close): code holding the gate as a Backend
    # (the live output, the CLI) relies on every one of them.
    gate, mock, clock = _gate()
    assert gate.servo_names == NAMES
    gate.connect()
    assert gate.mode == "running" and all(mock.torque.values())
    clock.t += DT
    gate.write_targets({"jaw": 10.0})  # bounded like send: one frame of acceleration from rest
    assert mock.writes[-1].targets["jaw"] == pytest.approx(
        RIG.servo("jaw").neutral + RIG.servo("jaw").max_accel * DT * DT)
    assert set(gate.read_state()) == set(NAMES)
    gate.disable_torque(["jaw"])
    assert gate.torque_on and not mock.torque["jaw"] and mock.torque["lid_l"]
    gate.disable_torque()
    assert not gate.torque_on and not any(mock.torque.values())
    gate.enable_torque()
    gate.close()
    assert gate.mode == "closed" and mock.closed and not any(mock.torque.values())


def test_send_on_a_gate_never_entered_starts_it_first() -> None:
    # Kills: send() not starting an idle gate (`if mode == "idle": start()` deleted).
    gate, mock, clock = _gate()
    clock.t += DT
    sent = gate.send({"jaw": 0.3})
    assert gate.mode == "running" and all(mock.torque.values())
    assert sent["jaw"] == pytest.approx(RIG.servo("jaw").neutral + RIG.servo("jaw").max_accel * DT * DT)
    gate.stop()
    assert not any(mock.torque.values())


def test_clear_fault_does_nothing_unless_a_fault_is_latched() -> None:
    # Kills: clear_fault losing its `mode != "fault"` guard: on a running gate it re-seeded and
    # re-enabled torque mid-motion; on a closed one it read a closed bus and left mode "fault".
    gate, mock, clock = _gate()
    with gate:
        clock.t += DT
        gate.send({"jaw": 0.3})
        log_before = list(mock.torque_log)
        gate.clear_fault()
        assert gate.mode == "running" and mock.torque_log == log_before and not gate.stats.faults
    gate.clear_fault()
    assert gate.mode == "closed" and not gate.stats.faults


def test_after_a_torque_off_fault_the_gate_resumes_from_the_sagged_pose() -> None:
    # Kills: clear_fault not re-reading the pose (`_seed_from_state()` deleted): the rate
    # limiter went on from the pose before the fault and the first command jumped from where
    # the head had sagged to with torque off.
    gate, mock, clock = _gate()
    jaw = RIG.servo("jaw")
    with gate:
        for _ in range(30):
            clock.t += DT
            gate.send({"jaw": 0.4})
        mock.inject("overload", "jaw", count=1)
        clock.t += DT
        gate.send({"jaw": 0.4})
        assert gate.fault.action == "torque_off" and not any(mock.torque.values())
        mock.position["jaw"] = jaw.min  # the jaw fell shut with torque off
        mock.clear_faults()
        clock.t += 1.0
        gate.clear_fault()
        clock.t += DT
        gate.send({"jaw": 0.4})
    assert mock.writes[-1].targets["jaw"] <= jaw.min + jaw.max_speed * DT + 1e-12


def _slow(rig, speeds: dict[str, tuple[float, float]]):
    servos = tuple(dataclasses.replace(s, max_speed=speeds[s.name][0], max_accel=speeds[s.name][1])
                   if s.name in speeds else s for s in rig.servos)
    return dataclasses.replace(rig, servos=servos)


@given(lip_speed=st.floats(0.3, 3.0), lip_accel=st.floats(20, 300), jaw_open=st.floats(0.25, 0.45),
       lips_goal=st.floats(0.0, 1.0), second=st.booleans())
@settings(derandomize=True, max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_rate_limiting_never_breaks_the_lips_constraint_whatever_the_caps(lip_speed, lip_accel, jaw_open,
                                                                         lips_goal, second) -> None:
    # Kills: the constraint repair after rate limiting deleted (`if self._a.size and any(A s < b)`)
    # or its result dropped (`s = s2`): the jaw closing faster than slow lips open moves each
    # joint by its own cap, and the lips pass through each other although the start and the
    # goal both keep them apart; `any` -> `all` there (a second constraint that holds hid the
    # broken one); the repair box not the velocity box (`last -/+ vmax*dt` flipped).
    rig = _slow(RIG, {"upper_lip": (lip_speed, lip_accel), "lower_lip": (lip_speed, lip_accel)})
    (con,) = rig.constraints
    if second:
        rig = dataclasses.replace(rig, constraints=(con, dataclasses.replace(con, name="far", terms={"cheek_l": 1.0},
                                                                             min=-10.0)))
    gate, mock, clock = _gate(rig)
    mock.position.update({"jaw": jaw_open, "upper_lip": -0.15, "lower_lip": -0.2})
    goal = {"jaw": 0.0, "upper_lip": 0.35 * lips_goal, "lower_lip": 0.5 * lips_goal}
    assert sum(c * goal[n] for n, c in con.terms.items()) >= con.min  # a feasible goal
    with gate:
        for _ in range(60):  # the jaw shuts in ~10 frames, well before slow lips are open
            clock.t += DT
            gate.send(goal)
    vmax = np.array([sv.max_speed for sv in rig.servos])
    prev = None
    for w in mock.writes:
        assert sum(c * w.targets[n] for n, c in con.terms.items()) >= con.min - 1e-9, "the lips crossed"
        q = np.array([w.targets[n] for n in NAMES])
        if prev is not None:
            assert np.all(np.abs(q - prev) <= vmax * DT + 1e-9), "a velocity cap was exceeded"
        prev = q


def test_a_lost_servo_that_answers_again_rejoins_from_rest(caplog) -> None:
    # Kills: _rejoin keeping the servo's old velocity (`_vel[i] = 0.0` deleted): a servo that
    # browned out while moving rejoined at its old speed, past the acceleration cap from rest;
    # and the rejoin not logged (the operator is told it is back).
    gate, mock, clock = _gate()
    lid = RIG.servo("lid_l")
    assert "lid_l" in RIG.safety.continue_without
    with gate:
        for _ in range(5):  # the lid opening at speed
            clock.t += DT
            gate.send({"lid_l": lid.max})
        mock.inject("comm", "lid_l", on="read", count=1)
        mock.torque["lid_l"] = False  # it lost power: it stops where it is
        clock.t += DT
        gate.send({"lid_l": lid.max})
        assert gate.degraded == {"lid_l"} and gate.mode == "running"
        clock.t += DT
        gate.send({"lid_l": lid.max})  # its state is read again: it rejoins
        assert not gate.degraded and mock.torque["lid_l"]
        assert any("lid_l" in r.getMessage() and "answers again" in r.getMessage() for r in caplog.records)
        before = mock.position["lid_l"]
        clock.t += DT
        gate.send({"lid_l": lid.max})
    assert abs(mock.writes[-1].targets["lid_l"] - before) <= lid.max_accel * DT * DT + 1e-12


def test_every_fault_is_kept_in_the_stats() -> None:
    # Kills: a latched fault not appended to stats.faults (the --json stats lost it).
    gate, mock, clock = _gate()
    with gate:
        clock.t += DT
        gate.send({"jaw": 0.3})
        mock.inject("overload", "jaw", count=1)
        clock.t += DT
        gate.send({"jaw": 0.3})
    (event,) = gate.stats.faults
    assert event is gate.fault and event.kind == "overload" and event.action == "torque_off"
    assert gate.stats.as_dict()["faults"][0]["servo"] == "jaw"


def test_clip_limits_accepts_a_fixed_joint() -> None:
    # Kills: `lo > hi` -> `lo >= hi` in clip_limits (a joint with min == max was refused).
    safe, clipped = clip_limits([0.5, 0.1], [0.2, -1.0], [0.2, 1.0])
    assert safe.tolist() == [0.2, 0.1] and clipped.tolist() == [True, False]


@given(y=st.lists(st.floats(-2, 2), min_size=3, max_size=3), a=st.lists(_coef, min_size=3, max_size=3),
       b=st.floats(-2, 2))
@settings(derandomize=True, max_examples=100, deadline=None)
def test_without_a_box_the_projection_is_onto_the_half_space(y, a, b) -> None:
    # Kills: the last return of the exact projection (the crossing beyond every breakpoint, as
    # with no joint box) deleted, and its `slope <= 0` test turned into `slope <= 1`.
    y_a, a_a = np.array(y), np.array(a)
    x, _ = project_constraints(y_a, a_a[None, :], np.array([b]))
    gap = b - a_a @ y_a
    expected = y_a + max(gap, 0.0) / (a_a @ a_a) * a_a
    np.testing.assert_allclose(x, expected, rtol=0, atol=1e-9)
    # one joint boxed, the others free: the crossing lies past the boxed joint's breakpoint
    # (kills `brk <= prev_lam` -> `<`, which kept the clipped joint in the slope)
    lo, hi = np.array([-0.05, -np.inf, -np.inf]), np.array([0.05, np.inf, np.inf])
    y_b = np.clip(y_a, lo, hi)
    x, _ = project_constraints(y_b, a_a[None, :], np.array([b]), lo, hi, rounds=1)
    np.testing.assert_allclose(x, _nearest_on_one_halfspace(y_b, a_a, b, lo, hi), rtol=0, atol=1e-7)


def test_check_every_below_one_still_checks_every_frame() -> None:
    # Kills: `max(1, int(check_every))` -> `max(0, ...)` (a modulo by zero on the first frame).
    clock = Clock()
    mock = MockBackend(RIG, clock=clock)
    gate = SafetyGate(mock, RIG, clock=clock, sleep=clock.sleep, check_every=0)
    with gate:
        mock.inject("overload", "jaw", count=1)
        clock.t += DT
        gate.send({"jaw": 0.3})
        assert gate.mode == "fault"


class _CountingMock(MockBackend):
    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.calls: list[str] = []

    def connect(self) -> None:
        self.calls.append("connect")
        super().connect()

    def close(self) -> None:
        self.calls.append("close")
        super().close()


def test_the_gate_connects_once_and_closes_once(caplog) -> None:
    # Kills: start() without its `mode != "idle"` return (a second start reconnected and
    # re-seeded mid-run) and stop() without its `mode == "closed"` return (a second close
    # tried to switch torque off on a closed bus and logged an error).
    clock = Clock()
    mock = _CountingMock(RIG, clock=clock)
    gate = SafetyGate(mock, RIG, clock=clock, sleep=clock.sleep)
    gate.connect()
    with gate:
        clock.t += DT
        gate.send({"jaw": 0.3})
    n_torque = len(mock.torque_log)
    gate.close()
    assert mock.calls == ["connect", "close"]
    assert len(mock.torque_log) == n_torque and not [r for r in caplog.records if r.levelname == "ERROR"]


class _TimedMock(MockBackend):
    mark_names = ("write", "read")

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.marks = [1.0, 2.0]
        self.deadline: float | None = None

    def set_read_deadline(self, t: float | None) -> None:
        self.deadline = t


def test_the_gate_passes_the_backends_cycle_timing_through() -> None:
    # Kills: cycle_marks / cycle_mark_names returning None (the live output's cycle trace).
    clock = Clock()
    timed = _TimedMock(RIG, clock=clock)
    gate = SafetyGate(timed, RIG, clock=clock)
    gate.set_read_deadline(3.0)
    assert gate.cycle_marks == [1.0, 2.0] and gate.cycle_mark_names == ("write", "read") and timed.deadline == 3.0
    plain, _, _ = _gate()
    assert plain.cycle_marks is None and plain.cycle_mark_names == ()


def test_a_neutral_exit_stops_once_home_and_ends_when_writes_fail() -> None:
    # Kills: the easing loop's `and` turned to `or` (it ran on for its whole 10 s timeout after
    # reaching neutral) and its timeout / torque-off break deleted (a bus that stopped taking
    # writes while easing home hung the exit for ever; the harness counts that as a kill).
    rig = _with(safe_state="neutral")
    gate, mock, clock = _gate(rig)
    with gate:
        for _ in range(30):
            clock.t += DT
            gate.send({"jaw": 0.4})
        t_exit = clock.t
    assert clock.t - t_exit < 1.0 and mock.writes[-1].targets["jaw"] == pytest.approx(0.02, abs=1e-4)
    gate, mock, clock = _gate(rig)
    with gate:
        for _ in range(30):
            clock.t += DT
            gate.send({"jaw": 0.4})
        mock.inject("comm", "jaw")  # from now on no write goes through
        t_exit = clock.t
    assert gate.fault.action == "torque_off" and not any(mock.torque.values())
    assert clock.t - t_exit < 1.0, "the exit went on easing after torque was cut"
    assert not gate.torque_on


def test_clear_fault_rearms_the_watchdog_from_the_moment_of_clearing() -> None:
    # Kills: clear_fault not resetting the target time (`_t_target = _t_send = clock()` deleted):
    # the first tick after clearing a long fault tripped the watchdog at once.
    gate, mock, clock = _gate()
    with gate:
        clock.t += DT
        gate.send({"jaw": 0.3})
        mock.inject("input_voltage", "jaw", count=1)
        clock.t += DT
        gate.send({"jaw": 0.3})
        mock.clear_faults()
        clock.t += 5.0
        gate.clear_fault()
        clock.t += DT
        gate.tick()
        assert gate.mode == "running" and gate.stats.watchdog_trips == 0


def test_two_frames_at_one_instant_hold_the_pose() -> None:
    # Kills: `dt > 0` -> `dt >= 0` in _step, before the rate limiter (dt 0 is refused there) and
    # before the velocity update (0/0).
    gate, mock, clock = _gate()
    with gate:
        for _ in range(5):
            clock.t += DT
            first = gate.send({"jaw": 0.4})
        second = gate.send({"jaw": 0.4})
        assert second == first
        clock.t += DT
        third = gate.send({"jaw": 0.4})
    assert np.isfinite(list(third.values())).all() and third["jaw"] >= first["jaw"]


def test_the_constraint_repair_is_counted_as_a_constraint_clip() -> None:
    # Kills: the repair's mask not merged into the constraint clips (`c_con = c_con | c_rep`).
    rig = _slow(RIG, {"upper_lip": (0.3, 20.0), "lower_lip": (0.3, 20.0)})
    gate, mock, clock = _gate(rig)
    mock.position.update({"jaw": 0.45, "upper_lip": -0.15, "lower_lip": -0.2})
    with gate:
        for _ in range(30):
            clock.t += DT
            gate.send({"jaw": 0.0, "upper_lip": 0.0, "lower_lip": 0.0})
    assert gate.stats.clips["jaw"]["constraint"] > 0


def test_a_read_error_while_easing_to_neutral_does_not_escalate() -> None:
    # Kills: write_failed defaulting to True in _fault_from / _fault: a failed state READ while
    # latched on neutral was taken for an ease that cannot be written and cut torque.
    gate, mock, clock = _gate()
    with gate:
        clock.t += DT
        gate.send({"jaw": 0.3})
        mock.inject("comm", "jaw", on="read", count=2)
        for _ in range(3):
            clock.t += DT
            gate.tick() if gate.mode == "fault" else gate.send({"jaw": 0.3})
        assert gate.fault.kind == "comm" and gate.fault.action == "neutral"
        assert all(mock.torque.values())


def test_clearing_a_fault_the_servo_still_reports_latches_it_again() -> None:
    # Kills: `mode == "fault" and fault is not None` -> `or` in _fault (after clear_fault the
    # fault is None while the mode is still "fault": the re-check crashed on None).
    gate, mock, clock = _gate()
    with gate:
        clock.t += DT
        gate.send({"jaw": 0.3})
        mock.inject("overheating", "jaw")  # until the servo cools (cleared)
        clock.t += DT
        gate.send({"jaw": 0.3})
        gate.clear_fault()  # too early: it still reports overheating
        assert gate.mode == "fault" and gate.fault.kind == "overheating"
        assert not any(mock.torque.values())


def test_a_later_milder_fault_never_relaxes_the_latched_action() -> None:
    # Kills: the severity check deleted (a hold-kind fault after a torque-off one replaced it).
    gate, mock, clock = _gate()
    with gate:
        clock.t += DT
        gate.send({"jaw": 0.3})
        mock.inject("overload", "jaw")
        clock.t += DT
        gate.send({"jaw": 0.3})
        mock.inject("input_voltage", "lid_l")
        for _ in range(3):
            clock.t += DT
            gate.tick()
            gate.send({"jaw": 0.3})
            gate._read_checked()
        assert gate.fault.kind == "overload" and gate.fault.action == "torque_off"
        assert [f.kind for f in gate.stats.faults] == ["overload"]


def test_one_zero_cap_among_many_is_refused() -> None:
    # Kills: `np.any(cap <= 0)` -> `np.all` (one servo with a zero cap went through).
    # and `<= 0` -> `< 0` or `<= 1` / `<= -1` (a zero cap went through, or a slow one was refused)
    for caps in (RateCaps(max_speed=np.array([1.0, 0.0]), max_accel=1.0),
                 RateCaps(max_speed=1.0, max_accel=np.array([1.0, -1.0])),
                 RateCaps(max_speed=1.0, max_accel=0.0), RateCaps(max_speed=0.0, max_accel=1.0)):
        with pytest.raises(ValueError, match="caps must be > 0"):
            limit_rate([1.0, 1.0], [0.0, 0.0], [0.0, 0.0], DT, caps)
    safe, _ = limit_rate(1.0, 0.0, 0.0, DT, RateCaps(max_speed=0.5, max_accel=0.5))
    assert safe == pytest.approx(0.5 * DT * DT)


def test_a_measured_start_velocity_past_the_cap_is_flagged_as_both_caps() -> None:
    # Kills: the disjoint-windows test (`empty`) with np.maximum -> np.minimum: a start-up velocity
    # the caps did not produce binds the velocity cap and is counted as an acceleration clip too.
    _, clipped = limit_rate(10.0, 0.0, 10.0, DT, RateCaps(max_speed=2.0, max_accel=20.0))
    assert bool(clipped.velocity) and bool(clipped.acceleration)


def test_an_infeasible_box_gives_its_closest_corner_for_any_coefficients() -> None:
    # Kills: `prev_lam * a` -> `prev_lam / a` in the infeasible return (unit coefficients hid it).
    for coef in ([2.0, 0.5], [2.0, 2.0]):
        a, b = np.array([coef]), np.array([5.0])
        x, _ = project_constraints([-0.5, -0.5], a, b, [-0.5, -0.5], [-0.4, -0.3], rounds=1)
        np.testing.assert_allclose(x, [-0.4, -0.3], rtol=0, atol=1e-12)


def test_the_watchdog_trips_after_watchdog_ms_not_before() -> None:
    # Kills: `> watchdog_ms` -> `>=`, and the seconds-to-ms factor 1000 changed (1001, 2000):
    # the watchdog fired early, at or before its configured time.
    ms = RIG.safety.watchdog_ms
    for elapsed_ms, trips in ((ms - 0.1, 0), (ms, 0), (ms + 1.0, 1)):
        gate, _, clock = _gate()
        with gate:
            clock.t += elapsed_ms / 1000.0
            gate.tick()
            assert gate.stats.watchdog_trips == trips, elapsed_ms


def test_a_gap_of_two_frames_restarts_from_rest() -> None:
    # Kills: the missed-frames threshold 1.5 frames raised (2.5, 3.0): after two missed frames
    # the servos have held the last goal, so motion restarts from rest.
    gate, mock, clock = _gate()
    lid = RIG.servo("lid_l")
    with gate:
        for _ in range(4):
            clock.t += DT
            gate.send({"lid_l": lid.max})
        before = mock.writes[-1].targets["lid_l"]
        clock.t += 2 * DT
        gate.send({"lid_l": lid.max})
    assert abs(mock.writes[-1].targets["lid_l"] - before) <= lid.max_accel * DT * DT + 1e-12


def test_an_early_frame_moves_only_as_far_as_its_time_allows() -> None:
    # Kills: the step's dt not bounded by the time since the last send (`max(now - t, 0.0)` ->
    # `max(now - t, 1)`): a frame half a period early moved a whole period at full speed.
    gate, mock, clock = _gate()
    jaw = RIG.servo("jaw")
    with gate:
        for _ in range(4):
            clock.t += DT
            gate.send({"jaw": jaw.max})
        before = mock.writes[-1].targets["jaw"]
        clock.t += DT / 2
        gate.send({"jaw": jaw.max})
    assert abs(mock.writes[-1].targets["jaw"] - before) <= jaw.max_speed * DT / 2 + 1e-12


def test_a_temperature_at_the_limit_is_not_a_fault() -> None:
    # Kills: `temperature > max_temperature_c` -> `>=` (the limit is "above", config/rig.toml).
    gate, mock, clock = _gate()
    with gate:
        mock.temperature["jaw"] = RIG.safety.max_temperature_c
        clock.t += DT
        gate.send({"jaw": 0.3})
        assert gate.mode == "running"
        mock.temperature["jaw"] = RIG.safety.max_temperature_c + 0.5
        clock.t += DT
        gate.send({"jaw": 0.3})
        assert gate.fault.kind == "overheating"


def test_a_connect_that_fails_closes_the_backend() -> None:
    # Kills: __enter__ not stopping the gate when start() raises (the port was left open).
    gate, mock, _ = _gate()
    mock.inject("crash", on="connect")
    with pytest.raises(RuntimeError):
        with gate:
            pass
    assert mock.closed and gate.mode == "closed"


def test_ctrl_c_while_easing_home_cuts_torque_and_is_raised() -> None:
    # Kills: the except branch of the neutral exit (torque off on Ctrl-C or a crash while easing)
    # with its torque-off or its re-raise deleted.
    rig = _with(safe_state="neutral")
    clock = Clock()
    mock = MockBackend(rig, clock=clock)

    def sleep(dt: float) -> None:
        raise KeyboardInterrupt

    gate = SafetyGate(mock, rig, clock=clock, sleep=sleep)
    with pytest.raises(KeyboardInterrupt):
        with gate:
            for _ in range(10):
                clock.t += DT
                gate.send({"jaw": 0.4})
    assert not any(mock.torque.values()) and not gate.torque_on and mock.closed


@pytest.mark.parametrize("action", ["torque_off", "hold"])
def test_a_watchdog_policy_other_than_neutral_latches_a_fault(action) -> None:
    # Kills: the watchdog's non-neutral branch (`_fault("watchdog", ...)`, `return {}`) deleted.
    rig = _with(fault_policy={**RIG.safety.fault_policy, "watchdog": action})
    gate, mock, clock = _gate(rig)
    with gate:
        clock.t += DT
        gate.send({"jaw": 0.3})
        clock.t += rig.safety.watchdog_ms / 1000 + 0.01
        assert gate.tick() == {}
        assert gate.mode == "fault" and gate.fault.kind == "watchdog" and gate.fault.action == action
        assert all(mock.torque.values()) == (action == "hold")


class _NoTorqueMock(MockBackend):
    def enable_torque(self, names=None) -> None:
        raise ServoFaultError("servo jaw (id 4) refuses torque", servo="jaw", kind="overload")


class _KeepAliveMock(MockBackend):
    def keep_alive(self) -> None:
        raise RobotError("the bus is gone")  # no kind: a comm fault


def test_a_servo_refusing_torque_and_a_failing_keep_alive_are_faults() -> None:
    # Kills: start() not turning a refused torque-on into a fault (`_fault_from(e)` deleted), the
    # keep-alive failure not latched (`_fault_from(e, write_failed=True)`, `return {}` deleted),
    # and a fault without a kind no longer taken for comm (`kind or "comm"` -> `and`).
    clock = Clock()
    gate = SafetyGate(_NoTorqueMock(RIG, clock=clock), RIG, clock=clock)
    with gate:
        assert gate.mode == "fault" and gate.fault.kind == "overload"
    clock = Clock()
    mock = _KeepAliveMock(RIG, clock=clock)
    gate = SafetyGate(mock, RIG, clock=clock, sleep=clock.sleep)
    with gate:
        clock.t += DT
        gate.send({"jaw": 0.3})
        clock.t += DT
        assert gate.tick() == {}
        assert gate.mode == "fault" and gate.fault.kind == "comm"


def test_a_milder_hardware_fault_while_latched_on_neutral_does_not_cut_torque() -> None:
    # Kills: `_fault(..., write_failed=False)` defaulting to True: a hold-kind hardware error
    # reported while the head eased to neutral after a comm fault was taken for a failed write
    # and cut torque.
    gate, mock, clock = _gate()
    with gate:
        clock.t += DT
        gate.send({"jaw": 0.3})
        mock.inject("comm", "jaw", on="read", count=1)
        clock.t += DT
        gate.send({"jaw": 0.3})
        assert gate.fault.action == "neutral"
        mock.inject("input_voltage", "lid_l")
        for _ in range(3):
            clock.t += DT
            gate.tick()
        assert gate.fault.kind == "comm" and gate.fault.action == "neutral" and all(mock.torque.values())


def test_one_inverted_joint_limit_among_many_is_refused() -> None:
    # Kills: `np.any(lo > hi)` -> `np.all` in clip_limits.
    with pytest.raises(ValueError, match="lo <= hi"):
        clip_limits([0.0, 0.0], [0.0, 1.0], [1.0, 0.0])
