"""The SafetyGate in front of a MockBackend: limits and rate caps on any target stream, the
watchdog, the fault policy per kind, and the safe state on every way out."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot.config import load_rig
from robot.errors import SafetyError, UnknownServoError
from robot.safety import SafetyGate, constraint_matrix
from robot.simulated import MockBackend

RIG = load_rig()
NAMES = RIG.servo_names
LO = np.array([s.min for s in RIG.servos])
HI = np.array([s.max for s in RIG.servos])
VMAX = np.array([s.max_speed for s in RIG.servos])
AMAX = np.array([s.max_accel for s in RIG.servos])
NEUTRAL = np.array([s.neutral for s in RIG.servos])
A, B = constraint_matrix(RIG)
IN_CONSTRAINT = np.any(A != 0, axis=0)


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


def _gate(rig=RIG, backend=None):
    clock = Clock()
    mock = backend or MockBackend(rig, clock=clock)
    return SafetyGate(mock, rig, clock=clock, sleep=clock.sleep), mock, clock


def _writes(mock: MockBackend) -> tuple[np.ndarray, np.ndarray]:
    t = np.array([w.time for w in mock.writes])
    q = np.array([[w.targets[n] for n in NAMES] for w in mock.writes])
    return t, q


def _check_stream(mock: MockBackend, dt_nominal: float, check_accel: bool) -> None:
    if not mock.writes:
        return
    t, q = _writes(mock)
    q = np.vstack([NEUTRAL, q])  # the mock starts at neutral, the gate seeds from it
    assert np.all(q >= LO - 1e-12) and np.all(q <= HI + 1e-12), "a joint limit was exceeded"
    assert np.all(A @ q.T >= B[:, None] - 1e-9), "a cross-joint constraint was violated"
    dts = np.minimum(np.diff(np.concatenate([[t[0] - dt_nominal], t])), dt_nominal)
    step = np.abs(np.diff(q, axis=0))
    assert np.all(step <= VMAX * dts[:, None] + 1e-9), "a velocity cap was exceeded"
    if check_accel:
        vel = np.vstack([np.zeros(len(NAMES)), np.diff(q, axis=0) / dts[:, None]])
        dv = np.abs(np.diff(vel, axis=0))[:, ~IN_CONSTRAINT]
        assert np.all(dv <= AMAX[~IN_CONSTRAINT] * dts[:, None] + 1e-7), "an acceleration cap was exceeded"


_value = st.one_of(st.floats(-3, 3), st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e9]))
_frame = st.dictionaries(st.sampled_from(NAMES), _value, max_size=len(NAMES))


@given(frames=st.lists(_frame, min_size=1, max_size=60))
@settings(derandomize=True, max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_property_nothing_sent_exceeds_a_limit_or_a_rate_cap(frames) -> None:
    gate, mock, clock = _gate()
    with gate:
        for f in frames:
            clock.t += 1 / 60
            gate.send(f)
    assert len(mock.writes) >= len(frames)
    _check_stream(mock, 1 / 60, check_accel=True)


@given(start=st.lists(st.floats(-1.0, 1.0), min_size=len(NAMES), max_size=len(NAMES)),
       frames=st.lists(_frame, min_size=1, max_size=30))
@settings(derandomize=True, max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_property_a_start_pose_outside_the_limits_goes_to_the_nearest_limit_then_obeys_the_caps(start, frames) -> None:
    # Servos that sagged past their limits with torque off: the limits are absolute, so the first
    # command puts each on its nearest limit (no further: never through the range); from there on
    # every step obeys the speed cap and nothing leaves the limits or the constraints.
    gate, mock, clock = _gate()
    q0 = np.where(np.abs(start) > 0.5, np.where(np.array(start) > 0, HI, LO) + np.array(start), NEUTRAL)
    for n, v in zip(NAMES, q0):
        mock.position[n] = float(v)
    with gate:
        for f in frames:
            clock.t += 1 / 60
            gate.send(f)
    _, q = _writes(mock)
    assert np.all(q >= LO - 1e-12) and np.all(q <= HI + 1e-12), "a joint limit was exceeded"
    # A start that breaks a constraint too is repaired as fast as the speed caps allow: from the
    # first command on, the violation never grows.
    violation = np.minimum(A @ q.T - B[:, None], 0.0)
    assert np.all(np.diff(violation, axis=1) >= -1e-9), "a cross-joint constraint violation grew"
    first = np.abs(q[0] - np.clip(q0, LO, HI))
    assert np.all(first <= VMAX / 60 + 1e-9), "the first step went past the nearest limit"
    assert np.all(np.abs(np.diff(q, axis=0)) <= VMAX / 60 + 1e-9), "a velocity cap was exceeded"


@given(frames=st.lists(st.tuples(_frame, st.floats(0, 0.4), st.booleans()), min_size=1, max_size=40))
@settings(derandomize=True, max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_property_jittered_timing_and_watchdog_keep_limits_and_speed(frames) -> None:
    # irregular frame times, stalls past the watchdog and ticks between frames
    gate, mock, clock = _gate()
    with gate:
        for f, gap, tick in frames:
            clock.t += gap
            if tick:
                gate.tick()
            else:
                gate.send(f)
    _check_stream(mock, 1 / 60, check_accel=False)


def test_send_returns_what_was_written_and_counts_clips() -> None:
    gate, mock, clock = _gate()
    with gate:
        clock.t += 1 / 60
        sent = gate.send({"jaw": 5.0})
        assert set(sent) == set(NAMES)
        assert sent == mock.writes[-1].targets
        for _ in range(60):
            clock.t += 1 / 60
            sent = gate.send({"jaw": 5.0})
    assert sent["jaw"] == pytest.approx(RIG.servo("jaw").max)
    clips = gate.stats.clips["jaw"]
    assert clips["limit"] == 61
    assert clips["velocity"] > 0 and clips["acceleration"] > 0
    assert gate.stats.by_kind()["limit"] == 61
    assert gate.stats.as_dict()["frames"] == 61


def test_lips_cannot_close_through_each_other() -> None:
    gate, mock, clock = _gate()
    with gate:
        for _ in range(120):
            clock.t += 1 / 60
            sent = gate.send({"upper_lip": -0.2, "lower_lip": -0.2})
    q = np.array([sent[n] for n in NAMES])
    assert np.all(A @ q >= B - 1e-9), "the lips closed through each other"
    lips = RIG.constraints[0]
    assert sum(c * sent[n] for n, c in lips.terms.items()) == pytest.approx(lips.min, abs=1e-6)
    assert gate.stats.clips["upper_lip"]["constraint"] > 0


def test_bad_targets_are_refused_or_held() -> None:
    gate, _, clock = _gate()
    with gate:
        with pytest.raises(UnknownServoError, match="no servo named 'jw'.*jaw"):
            gate.send({"jw": 0.1})
        clock.t += 1 / 60
        sent = gate.send({"jaw": float("nan")})
        assert sent["jaw"] == pytest.approx(RIG.servo("jaw").neutral)
        assert gate.stats.clips["jaw"]["nonfinite"] == 1
    with pytest.raises(SafetyError, match="closed"):
        gate.send({"jaw": 0.1})


def test_gate_refuses_a_backend_without_the_rig_servos() -> None:
    small = dataclasses.replace(RIG, servos=RIG.servos[:3], constraints=())
    with pytest.raises(SafetyError, match="has no servo"):
        SafetyGate(MockBackend(small), RIG)


def test_watchdog_eases_to_neutral_under_the_caps_and_resumes() -> None:
    gate, mock, clock = _gate()
    with gate:
        for _ in range(60):
            clock.t += 1 / 60
            gate.send({"jaw": 0.4, "lid_l": 1.0})
        assert gate.tick() == {}  # fresh target: nothing to do
        n_before = len(mock.writes)
        clock.t += RIG.safety.watchdog_ms / 1000 + 0.01
        out = gate.tick()
        assert gate.mode == "watchdog" and gate.stats.watchdog_trips == 1
        assert out and out["jaw"] < 0.4
        for _ in range(120):
            clock.t += 1 / 60
            out = gate.tick()
        assert out["jaw"] == pytest.approx(RIG.servo("jaw").neutral, abs=1e-6)
        assert len(mock.writes) > n_before
        clock.t += 1 / 60
        gate.send({"jaw": 0.3})
        assert gate.mode == "running"
    _check_stream(mock, 1 / 60, check_accel=False)


@pytest.mark.parametrize("kind", sorted(RIG.safety.fault_policy))
def test_every_fault_reaches_its_safe_state_within_one_cycle(kind: str, caplog) -> None:
    action = RIG.safety.fault_policy[kind]
    gate, mock, clock = _gate()
    servo = "jaw"
    with caplog.at_level(logging.WARNING, logger="robot.safety"), gate:
        for _ in range(60):  # settle at 0.3
            clock.t += 1 / 60
            gate.send({"jaw": 0.3})
        last = dict(mock.writes[-1].targets)
        n = len(mock.writes)
        if kind == "watchdog":
            clock.t += RIG.safety.watchdog_ms / 1000 + 0.01
            gate.tick()  # the cycle in which the watchdog trips
            assert gate.stats.watchdog_trips == 1
            assert any("watchdog" in r.getMessage() for r in caplog.records)
        else:
            # a dropped reply, or a hardware error reported until the servo is rebooted
            mock.inject(kind, servo, count=1 if kind == "comm" else None)
            clock.t += 1 / 60
            gate.send({"jaw": 0.45})  # the cycle in which the fault happens
            assert gate.mode == "fault"
            assert gate.fault.kind == kind and gate.fault.servo == servo and gate.fault.action == action
            assert "jaw" in gate.fault.message and "id 4" in gate.fault.message
            assert any(kind in r.getMessage() and "jaw" in r.getMessage() for r in caplog.records)
            held, n = dict(mock.position), len(mock.writes)
            if action != "neutral":
                clock.t += 1 / 60
                gate.send({"jaw": 0.45})
        if action == "torque_off":
            assert not any(mock.torque.values())
        elif action == "hold":
            assert all(mock.torque.values())
            assert mock.position == held and len(mock.writes) == n  # nothing new is sent
        else:  # neutral: from this cycle on moving toward neutral, not toward the new target
            if kind != "watchdog":
                clock.t += 1 / 60
                gate.send({"jaw": 0.45})
            assert all(mock.torque.values())
            assert mock.writes[-1].targets["jaw"] < last["jaw"]
    assert not any(mock.torque.values())  # the rig's safe_state on exit


def test_a_fault_while_easing_to_neutral_escalates_to_torque_off() -> None:
    gate, mock, clock = _gate()
    with gate:
        clock.t += 1 / 60
        gate.send({"jaw": 0.3})
        mock.inject("comm", "jaw")  # until cleared: the bus is gone
        clock.t += 1 / 60
        gate.send({"jaw": 0.3})
        assert gate.fault.action == "neutral"
        clock.t += 1 / 60
        gate.tick()
        assert gate.fault.action == "torque_off"
        assert not any(mock.torque.values())
        mock.clear_faults()
        gate.clear_fault()
        assert gate.mode == "running" and all(mock.torque.values())


@pytest.mark.parametrize("how", ["exception", "keyboard_interrupt", "backend_crash"])
def test_torque_is_off_after_a_crash_in_the_middle_of_playback(how: str) -> None:
    gate, mock, clock = _gate()
    expected = {"exception": ValueError, "keyboard_interrupt": KeyboardInterrupt,
                "backend_crash": RuntimeError}[how]
    with pytest.raises(expected):
        with gate:
            for k in range(100):
                clock.t += 1 / 60
                gate.send({"jaw": 0.2 + 0.1 * np.sin(k / 10)})
                assert all(mock.torque.values())
                if k == 50:
                    if how == "exception":
                        raise ValueError("bug in the caller")
                    if how == "keyboard_interrupt":
                        raise KeyboardInterrupt
                    mock.inject("crash")
    assert not any(mock.torque.values())
    assert mock.closed
    assert mock.torque_log[-1][2] is False


def test_safe_state_neutral_eases_home_before_closing() -> None:
    rig = dataclasses.replace(RIG, safety=dataclasses.replace(RIG.safety, safe_state="neutral"))
    gate, mock, clock = _gate(rig)
    with gate:
        for _ in range(60):
            clock.t += 1 / 60
            gate.send({"jaw": 0.4})
    assert mock.writes[-1].targets["jaw"] == pytest.approx(rig.servo("jaw").neutral, abs=1e-4)
    assert all(mock.torque.values())  # neutral keeps holding the pose
    _check_stream(mock, 1 / 60, check_accel=True)


def test_a_servo_reporting_a_fault_at_start_never_gets_torque() -> None:
    clock = Clock()
    mock = MockBackend(RIG, clock=clock)
    mock.inject("overload", "lid_r")
    gate = SafetyGate(mock, RIG, clock=clock)
    with gate:
        assert gate.mode == "fault" and gate.fault.servo == "lid_r"
        assert not any(mock.torque.values())


def test_after_a_stall_motion_restarts_from_rest() -> None:
    gate, mock, clock = _gate()
    with gate:
        for _ in range(4):  # the lid is opening fast
            clock.t += 1 / 60
            gate.send({"lid_l": 1.2})
        clock.t += 0.2  # the synthesis stalled for 12 frames; the lid held its last goal
        before = mock.writes[-1].targets["lid_l"]
        gate.send({"lid_l": 1.2})
        step = abs(mock.writes[-1].targets["lid_l"] - before)
    lid = RIG.servo("lid_l")
    assert step <= lid.max_accel * (1 / 60) ** 2 + 1e-12  # from rest: one frame of acceleration
