"""A non-finite command computed inside the safety chain never reaches the servos.

The inputs are checked where they enter (markers, tracks and motion files refuse NaN; the gate
holds a non-finite target at the last finite goal), but the gate's own computation (the rate
limiter, the constraint projections, a backend's state read) is the last step before the bus.
Before the gate checked its command, a NaN or inf made by that step went to
``DynamixelBackend.write_targets``, whose tick conversion raised a bare ValueError /
OverflowError out of the show (the frame lost, the exit's torque-off dropping the head). Now the
frame is refused whole, the servos keep the last command the gate checked, and a ``nonfinite``
fault (action ``hold``) is latched, logged once and counted (docs/robot.md, "Non-finite
commands"). Everything here runs the real SDK on the simulated Protocol 2.0 chain, except the
state-read seam, which a Dynamixel bus cannot produce (its positions are integer ticks)."""

from __future__ import annotations

import dataclasses
import logging
import math
from contextlib import contextmanager
from unittest import mock

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import robot.safety
from robot.config import load_rig
from robot.dynamixel.tables import Reg
from robot.safety import SafetyGate
from robot.simulated import MockBackend
from tests.robot.conftest import ManualClock, SimRig

RIG = load_rig()
NAMES = RIG.servo_names
BAD = (math.nan, math.inf, -math.inf)


@contextmanager
def _chain_makes(bad_at: dict[int, dict[int, float]]):
    """The gate's rate limiter (its last computation before the write, with the repair
    projection) returns ``bad_at[call][joint]`` on its call-th use (0-based): a numeric fault
    inside the chain, as mutant 71 of docs/results/safety_mutation.md made one."""
    real = robot.safety.limit_rate
    calls = {"n": 0}

    def corrupted(*a, **kw):
        s, rc = real(*a, **kw)
        bad = bad_at.get(calls["n"], {})
        calls["n"] += 1
        if bad:
            s = s.copy()
            for j, v in bad.items():
                s[j] = v
        return s, rc

    with mock.patch.object(robot.safety, "limit_rate", corrupted):
        yield calls


def _goals(sr: SimRig) -> dict[str, int]:
    return {s.name: sr.chain.servo(s.id).get(Reg.GOAL_POSITION) for s in RIG.servos}


def _torque(sr: SimRig) -> dict[str, bool]:
    return {s.name: sr.chain.servo(s.id).torque for s in RIG.servos}


def _frame(sr: SimRig, gate: SafetyGate, targets: dict[str, float]) -> dict[str, float]:
    sent = gate.send(targets)
    sr.chain.advance_to(sr.chain.now + 1.0 / RIG.frame_rate)
    return sent


@pytest.mark.parametrize("bad", BAD, ids=["nan", "inf", "-inf"])
def test_a_nonfinite_command_is_never_written_the_servos_hold_and_a_fault_is_latched_once(sim_rig, bad,
                                                                                          caplog) -> None:
    jaw = NAMES.index("jaw")   # (in the lips constraint: a -inf is refused, not repaired)
    caplog.set_level(logging.WARNING, logger="robot.safety")
    with _chain_makes({4: {jaw: bad}}), sim_rig.gate() as gate:
        for _ in range(4):
            _frame(sim_rig, gate, {"neck_yaw": 0.2, "jaw": 0.1})
        before = _goals(sim_rig)
        sent = _frame(sim_rig, gate, {"neck_yaw": 0.2, "jaw": 0.1})   # the chain computes `bad` for the jaw
        assert sent == {}
        assert _goals(sim_rig) == before, "a part of the refused frame reached the servos"
        assert all(_torque(sim_rig).values()), "the servos were to hold, torque on"
        assert gate.fault is not None and gate.fault.kind == "nonfinite" and gate.fault.action == "hold"
        assert gate.fault.servo == "jaw" and "jaw" in gate.fault.message
        for _ in range(5):   # latched: nothing more is written, the fault is logged once
            assert _frame(sim_rig, gate, {"neck_yaw": 0.1}) == {}
            gate.tick()
        assert _goals(sim_rig) == before
        stats = gate.stats.as_dict()
        assert stats["nonfinite_commands"] == 1
        assert [f["kind"] for f in stats["faults"]] == ["nonfinite"]
        assert sum("nonfinite" in r.getMessage() for r in caplog.records) == 1
    assert not any(_torque(sim_rig).values()), "the rig's safe state (torque_off) was not left at exit"


@pytest.mark.parametrize("hold_frames", [1, 30])
def test_after_clear_fault_a_finite_chain_resumes_from_where_the_servos_held(sim_rig, hold_frames) -> None:
    """clear_fault after a hold (torque kept, nothing written): DynamixelBackend.enable_torque
    used to refuse on the Bus Watchdog. Held for 30 frames every watchdog has fired (the goal
    writes were refused: "Access error"); held for one, the last servos' watchdogs fired while
    the first were set up one by one (three transfers each)."""
    jaw = NAMES.index("jaw")
    with _chain_makes({3: {jaw: math.nan}}), sim_rig.gate() as gate:
        for _ in range(4):
            _frame(sim_rig, gate, {"jaw": 0.3})
        assert gate.fault is not None and gate.fault.kind == "nonfinite"
        held = _goals(sim_rig)
        for _ in range(hold_frames):   # on hold: nothing is written
            sim_rig.chain.advance_to(sim_rig.chain.now + 1.0 / RIG.frame_rate)
            gate.tick()
        assert all(sim_rig.chain.servo(s.id).watchdog_fired for s in RIG.servos) == (hold_frames == 30)
        gate.clear_fault()
        assert gate.fault is None and all(_torque(sim_rig).values())
        sent = _frame(sim_rig, gate, {"jaw": 0.3})
        assert sent and all(math.isfinite(v) for v in sent.values())
        step = abs(_goals(sim_rig)["jaw"] - held["jaw"]) / sim_rig.backend().units["jaw"].ticks_per_rad
        assert step <= RIG.servo("jaw").max_speed / RIG.frame_rate + 2e-3


def test_an_exit_that_cannot_compute_the_way_home_holds_at_once_instead_of_spinning(make_sim_rig) -> None:
    """safe_state neutral: the exit eases home through the same chain; if that chain only makes
    NaN, the ease stops at the first refused frame (not after its 10 s timeout) and the servos
    hold where they are, torque on."""
    rig = dataclasses.replace(RIG, safety=dataclasses.replace(RIG.safety, safe_state="neutral"))
    sr = make_sim_rig(rig=rig)
    every = {k: {NAMES.index("jaw"): math.nan} for k in range(3, 10_000)}
    with _chain_makes(every) as calls:
        with sr.gate() as gate:
            for _ in range(3):
                _frame(sr, gate, {"jaw": 0.3})
            held = _goals(sr)
            t_exit = sr.chain.now
        assert sr.chain.now - t_exit < 0.5, "the exit spun on a chain that cannot compute a finite step"
        assert calls["n"] <= 5
    assert _goals(sr) == held
    assert all(_torque(sr).values())
    assert gate.fault is not None and gate.fault.kind == "nonfinite"


def test_a_rejoining_servo_whose_position_reads_nonfinite_waits_instead_of_crashing_the_show() -> None:
    """The state-read seam (a backend that is not a Dynamixel bus can report NaN): a lost servo
    (safety.continue_without) that answers again with a NaN position stays out until its
    position reads finite; the show neither crashes nor writes NaN."""
    clock = ManualClock()
    backend = MockBackend(RIG, clock=clock)
    gate = SafetyGate(backend, RIG, clock=clock, sleep=clock.sleep)
    real_read = backend.read_state
    nan_for = {"cheek_l"}

    def read_state(names=None):
        states = real_read(names)
        return {n: dataclasses.replace(s, position=math.nan) if n in nan_for else s for n, s in states.items()}

    backend.read_state = read_state  # type: ignore[method-assign]
    with gate:
        backend.inject("comm", "cheek_l", on="read", count=1)
        clock.advance(1 / RIG.frame_rate)
        gate.send({"jaw": 0.1})
        assert "cheek_l" in gate.degraded
        for _ in range(3):
            clock.advance(1 / RIG.frame_rate)
            sent = gate.send({"jaw": 0.1, "cheek_l": 0.1})
            assert sent and all(math.isfinite(v) for v in sent.values())
        assert "cheek_l" in gate.degraded and gate.fault is None
        nan_for.clear()
        clock.advance(1 / RIG.frame_rate)
        gate.send({"jaw": 0.1})
        assert "cheek_l" not in gate.degraded


_value = st.one_of(st.floats(-4.0, 4.0), st.sampled_from(BAD))
_frames = st.lists(st.lists(_value, min_size=len(NAMES), max_size=len(NAMES)), min_size=1, max_size=6)
_corrupt = st.dictionaries(st.integers(0, 7), st.dictionaries(st.integers(0, len(NAMES) - 1), st.sampled_from(BAD),
                                                              min_size=1, max_size=4), max_size=3)


@settings(derandomize=True, max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frames=_frames, corrupt=_corrupt)
def test_no_nonfinite_or_out_of_limit_goal_ever_reaches_the_bus(frames, corrupt) -> None:
    """NaN/inf in random places of the targets and of the chain's own command: every goal the
    simulated servos hold is inside the rig's tick range and moved by at most the velocity cap
    per frame; what the gate hands the backend is always finite; a corrupted command latches
    ``nonfinite`` and nothing after it is written."""
    sr = SimRig(RIG)
    backend = sr.backend()
    lo = {n: backend.tick_limits[n][0] for n in NAMES}
    hi = {n: backend.tick_limits[n][1] for n in NAMES}
    cap = {s.name: s.max_speed / RIG.frame_rate * backend.units[s.name].ticks_per_rad + 1.0 for s in RIG.servos}
    handed: list[dict[str, float]] = []
    real_write = backend.write_targets

    def write_targets(targets):
        handed.append(dict(targets))
        real_write(targets)

    backend.write_targets = write_targets  # type: ignore[method-assign]
    with _chain_makes(corrupt) as calls, sr.gate(backend) as gate:
        prev = _goals(sr)
        for q in frames:
            _frame(sr, gate, dict(zip(NAMES, q)))
            gate.tick()
            now = _goals(sr)
            for n in NAMES:
                assert lo[n] <= now[n] <= hi[n], (n, now[n])
                assert abs(now[n] - prev[n]) <= cap[n], (n, prev[n], now[n])
            prev = now
        if any(k < calls["n"] for k in corrupt):
            assert gate.fault is not None and gate.fault.kind == "nonfinite"
        assert (gate.stats.as_dict()["nonfinite_commands"] > 0) == (gate.fault is not None)
    assert all(math.isfinite(v) for t in handed for v in t.values())


def test_the_rig_can_ask_for_torque_off_on_a_nonfinite_command() -> None:
    rig = dataclasses.replace(RIG, safety=dataclasses.replace(
        RIG.safety, fault_policy={**RIG.safety.fault_policy, "nonfinite": "torque_off"}))
    clock = ManualClock()
    backend = MockBackend(rig, clock=clock)
    with _chain_makes({2: {NAMES.index("lid_l"): math.nan}}), \
            SafetyGate(backend, rig, clock=clock, sleep=clock.sleep) as gate:
        for _ in range(3):
            clock.advance(1 / rig.frame_rate)
            gate.send({"lid_l": 0.1})
        assert gate.fault is not None and gate.fault.kind == "nonfinite" and gate.fault.action == "torque_off"
        assert not any(backend.torque.values())
        assert all(math.isfinite(v) for w in backend.writes for v in w.targets.values())


def test_fault_policy_nonfinite_is_a_key_the_rig_file_accepts(tmp_path) -> None:
    text = RIG.path.read_text().replace('watchdog = "neutral" }', 'watchdog = "neutral", nonfinite = "torque_off" }')
    assert 'nonfinite = "torque_off"' in text
    path = tmp_path / "rig.toml"
    path.write_text(text)
    assert load_rig(path).safety.fault_policy["nonfinite"] == "torque_off"
