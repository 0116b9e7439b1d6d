"""Tests added by mutation testing of the rest of the safety chain (docs/results/safety_mutation.md,
"Session 24: S"): robot/backend.py, robot/dynamixel/backend.py and nsa/live/output_process.py.
Each test fails on mutants the other tests let through and names them (ids of that section)."""

from __future__ import annotations

import dataclasses
import logging
import types

import pytest

from robot.backend import TorqueReport, fault_kinds, torque_line
from robot.config import load_rig
from robot.dynamixel.tables import Reg
from robot.errors import CommError
from robot.safety import SafetyGate
from robot.simulated import MockBackend
from tests.robot.conftest import ManualClock, SimRig

RIG = load_rig()


def _with(rig=RIG, **safety):
    return dataclasses.replace(rig, safety=dataclasses.replace(rig.safety, **safety))


# --- robot/backend.py ------------------------------------------------------------------------
@pytest.mark.parametrize("bits, kinds", [(0x02, ["hardware"]), (0x40, ["hardware"]), (0x80, ["hardware"]),
                                         (0x24, ["overheating", "overload"]), (0x01, ["input_voltage"]),
                                         (0x100, []), (0x00, [])])
def test_hardware_error_bits_the_manual_does_not_name_are_a_hardware_fault(bits, kinds) -> None:
    """rb 1, 18, 35, 37: a bit outside the five named ones (a newer firmware's, a corrupted
    register) must still fault the servo, not pass as no error; only the register's byte counts."""
    assert fault_kinds(bits) == kinds


def test_a_servo_reporting_an_unnamed_hardware_bit_gets_the_hardware_fault_policy() -> None:
    clock = ManualClock()
    mock = MockBackend(RIG, clock=clock)
    with SafetyGate(mock, RIG, clock=clock, sleep=clock.sleep) as gate:
        mock.hardware_error["jaw"] = 0x40
        clock.advance(1 / RIG.frame_rate)
        gate.send({"jaw": 0.1})
        assert gate.fault is not None and gate.fault.kind == "hardware" and gate.fault.servo == "jaw"
        assert gate.fault.action == "torque_off" and not any(mock.torque.values())


def test_the_torque_line_says_what_is_true_for_every_kind_of_backend() -> None:
    """rb 3-7, 24-30, 42, 43, 53, 54: the last line of every run (only subprocess tests read it)."""
    confirmed = types.SimpleNamespace(torque_report=TorqueReport(18, tuple("abc"), ("d",), watchdog_ms=100))
    assert torque_line(confirmed, "torque_off") == confirmed.torque_report.line()
    assert torque_line(confirmed, "hold", torque_on=True).startswith("torque off: 3/18 servos confirmed")
    unreported = types.SimpleNamespace(torque_report=None)
    for safe in ("hold", "neutral"):
        assert torque_line(unreported, safe, torque_on=True) == \
            f"torque left on: safety.safe_state is {safe!r} (the servos hold; power them off to release)"
        assert torque_line(unreported, safe, torque_on=False) == "torque off: it was never switched on"
    assert torque_line(unreported, "torque_off", torque_on=True) == "torque off: it was never switched on"
    simulated = types.SimpleNamespace()
    assert torque_line(simulated, "neutral") == "torque left on: safety.safe_state is 'neutral'"
    assert torque_line(simulated, "torque_off") == "torque off: SimpleNamespace is simulated (no servos to confirm it)"


def _torque(sr: SimRig) -> list[bool]:
    return [sr.chain.servo(s.id).torque for s in sr.rig.servos]


def test_the_backend_as_a_context_manager_is_itself_and_leaves_torque_off_and_the_port_closed(sim_rig) -> None:
    """rb 32 (``return self`` deleted): ``with DynamixelBackend(...) as b`` gave None."""
    backend = sim_rig.backend()
    with backend as b:
        assert b is backend and b.connected
        b.enable_torque()
        assert all(_torque(sim_rig))
    assert not any(_torque(sim_rig)) and not backend.connected
    assert backend.torque_report is not None and len(backend.torque_report.confirmed) == len(RIG.servos)


@pytest.mark.parametrize("safe_state", ["hold", "neutral"])
def test_a_backend_whose_rig_keeps_torque_does_not_switch_it_off_on_exit(make_sim_rig, safe_state) -> None:
    """rb 55 (``connected and safe_state == "torque_off"`` -> ``or``): a rig whose safe state holds
    had its torque cut on every exit."""
    sr = make_sim_rig(rig=_with(safe_state=safe_state))
    backend = sr.backend()
    with backend:
        backend.enable_torque()
    assert all(_torque(sr)) and not backend.connected


def test_a_torque_off_that_fails_on_exit_is_said_and_the_port_is_still_closed(sim_rig, caplog) -> None:
    """rb 57: the error line is what tells the builder the head may still hold torque."""
    backend = sim_rig.backend()

    def fails(names=None):
        raise CommError("the adapter is gone", cause="port")

    with caplog.at_level(logging.ERROR, logger="robot.backend"):
        with backend:
            backend.enable_torque()
            backend.disable_torque = fails  # type: ignore[method-assign]
    assert not backend.connected
    assert any("could not disable torque on exit: the adapter is gone" in r.getMessage() for r in caplog.records)


def test_exit_of_a_backend_that_never_connected_does_not_try_a_torque_off(sim_rig, caplog) -> None:
    backend = sim_rig.backend()
    with caplog.at_level(logging.ERROR, logger="robot.backend"):
        backend.__exit__(None, None, None)
    assert not caplog.records   # (the `or` mutant of rb 55 logs a torque-off that cannot be sent)


# --- robot/dynamixel/backend.py --------------------------------------------------------------
def _playing(sr: SimRig, frames: int = 5):
    gate = sr.gate()
    gate.__enter__()
    sr.frames(gate, frames, lambda k: {"jaw": 0.05 * k})
    return gate


def test_a_watchdog_left_fired_is_said_at_connect(sim_rig, caplog) -> None:
    """dx 126: the line that tells the builder the last run did not end with a clean stop."""
    sim_rig.chain.servo(RIG.servo("jaw").id).set(Reg.BUS_WATCHDOG, 0xFF)
    with caplog.at_level(logging.INFO, logger="robot.dynamixel.backend"):
        with sim_rig.backend():
            pass
    assert any("bus watchdog had fired" in r.getMessage() and "jaw" in r.getMessage() for r in caplog.records)


def test_a_pause_shorter_than_the_bus_watchdog_is_no_recovery(sim_rig, caplog) -> None:
    """dx 213: a host silent for ~85 ms (past the 80 % mark where the backend looks, short of the
    servos' 100 ms) finds no servo stopped: nothing is cleared, re-armed or reported."""
    gate = _playing(sim_rig)
    try:
        sim_rig.chain.advance_to(sim_rig.chain.now + 0.07)   # + the frame just played: ~85 ms
        with caplog.at_level(logging.WARNING, logger="robot.dynamixel.backend"):
            sim_rig.frames(gate, 2, lambda k: {"jaw": 0.3})
        assert gate.backend.watchdog_recoveries == []
        assert not [r for r in caplog.records if "bus watchdog" in r.getMessage()]
    finally:
        gate.__exit__(None, None, None)


def test_torque_off_of_some_servos_leaves_the_others_holding(sim_rig) -> None:
    """dx 236: ``disable_torque(names)`` switched off the whole head."""
    with sim_rig.backend() as b:
        b.enable_torque()
        b.disable_torque(["jaw"])
        on = {s.name: sim_rig.chain.servo(s.id).torque for s in RIG.servos}
        assert not on["jaw"] and all(v for n, v in on.items() if n != "jaw")


def test_the_torque_off_broadcast_reaches_a_servo_whose_replies_are_lost(sim_rig) -> None:
    """dx 239: torque off is first one broadcast write, which needs no reply; a servo whose
    status packets no longer arrive is switched off by it (and reported unconfirmed)."""
    jaw = RIG.servo("jaw").id
    with sim_rig.backend() as b:
        b.enable_torque()
        sim_rig.chain.drop_replies(jaw, count=1000)
        with pytest.raises(CommError, match="jaw"):
            b.disable_torque()
        assert not sim_rig.chain.servo(jaw).torque
        assert b.torque_report is not None and b.torque_report.unconfirmed == ("jaw",)
        sim_rig.chain.faults.drop.clear()


def test_a_servo_that_missed_the_torque_off_broadcast_is_switched_off_one_by_one(sim_rig) -> None:
    """dx 799: the confirmation pass reads each servo's Torque Enable and writes 0 where it is
    still on; deleted, a servo that missed the broadcast kept torque and was reported confirmed."""
    with sim_rig.backend() as b:
        b.enable_torque()
        real = b.bus.broadcast_write
        b.bus.broadcast_write = lambda reg, value, spec: None if reg == Reg.TORQUE_ENABLE else real(reg, value, spec)
        b.disable_torque()
        assert not any(sim_rig.chain.servo(s.id).torque for s in RIG.servos)
        assert len(b.torque_report.confirmed) == len(RIG.servos)
        b.bus.broadcast_write = real


def test_torque_off_after_a_transfer_an_interrupt_cut_short(sim_rig) -> None:
    """dx 234, 235: Ctrl-C inside a transfer leaves the SDK's port busy (and a read open); the
    torque-off frees it first and every servo confirms."""
    with sim_rig.backend() as b:
        b.enable_torque()
        b.bus.port.is_using = True
        b.disable_torque()
        assert not any(sim_rig.chain.servo(s.id).torque for s in RIG.servos)
        assert len(b.torque_report.confirmed) == len(RIG.servos)


def test_a_backend_not_connected_refuses_to_keep_the_bus_alive(sim_rig) -> None:
    """dx 260: ``keep_alive`` of a backend never connected returned as if it had fed the bus."""
    backend = sim_rig.backend()
    with pytest.raises(CommError, match="not connected"):
        backend.keep_alive()
    with pytest.raises(CommError, match="not connected"):
        backend.read_state()


@pytest.mark.parametrize("ms, units", [(1, 1), (20, 1), (20.5, 2), (100, 5), (2540, 127), (9999, 127)])
def test_the_bus_watchdog_register_rounds_up_to_its_20_ms_unit(ms, units) -> None:
    """dx 514 (``max(1, ...)`` -> ``max(2, ...)``): a 20 ms watchdog was armed at 40 ms."""
    from robot.dynamixel.backend import bus_watchdog_units

    assert bus_watchdog_units(ms) == units


def test_torque_on_never_jumps_to_a_stale_goal(sim_rig) -> None:
    """dx 485, 486: a part moved by hand with torque off keeps its old Goal Position; torque on
    must first set the goal (and the group write's stored goal) to where the part is, or the
    servo jumps back at torque on, or at the next keep-alive."""
    jaw = sim_rig.chain.servo(RIG.servo("jaw").id)
    with sim_rig.backend() as b:
        start = jaw.get(Reg.PRESENT_POSITION)
        jaw.pos = float(start + 150)          # the builder opened the limp jaw by hand
        b.enable_torque()
        sim_rig.chain.advance_to(sim_rig.chain.now + 1 / RIG.frame_rate)   # before any keep-alive
        assert abs(jaw.get(Reg.PRESENT_POSITION) - (start + 150)) <= 1
        for _ in range(10):
            sim_rig.chain.advance_to(sim_rig.chain.now + 1 / RIG.frame_rate)
            b.keep_alive()
        assert abs(jaw.get(Reg.PRESENT_POSITION) - (start + 150)) <= 1
        assert abs(jaw.get(Reg.GOAL_POSITION) - (start + 150)) <= 1


def test_hardware_alerts_are_counted_only_when_a_status_packet_carries_the_alert_bit(sim_rig) -> None:
    """dx 594, 597, 746, 748: ``err & ALERT_BIT`` -> ``|`` read every servo's Hardware Error
    Status after every reply (18 more reads a frame); the count is how a builder sees a servo
    that keeps alerting."""
    jaw = RIG.servo("jaw").id
    gate = _playing(sim_rig, 10)
    try:
        assert sum(gate.backend.bus.stats.alerts.values()) == 0
        sim_rig.chain.hardware_error(jaw, "input_voltage")    # hold: the servo keeps answering
        sim_rig.frames(gate, 3)
        assert gate.fault is not None and gate.fault.kind == "input_voltage"
        assert set(gate.backend.bus.stats.alerts) == {jaw} and gate.backend.bus.stats.alerts[jaw] == 1
    finally:
        gate.__exit__(None, None, None)


def test_a_stall_is_recorded_with_how_long_the_host_was_silent(sim_rig) -> None:
    """dx 642: ``silent * 1000`` -> ``/``: the recovery's record said 0.0002 ms for a 150 ms stall."""
    gate = _playing(sim_rig)
    try:
        sim_rig.chain.advance_to(sim_rig.chain.now + 0.15)
        sim_rig.frames(gate, 1, lambda k: {"jaw": 0.2})
        (rec,) = gate.backend.watchdog_recoveries
        assert 150.0 <= rec["silent_ms"] <= 200.0 and len(rec["servos"]) == len(RIG.servos)
    finally:
        gate.__exit__(None, None, None)


def test_a_stall_in_a_pause_of_targets_leaves_each_servo_where_it_stopped(sim_rig) -> None:
    """dx 912, 216, 218, 219: the host stalls mid-motion while no new targets come (the gate only
    ticks); the recovery in ``keep_alive`` must set each stopped servo's goal to where it stopped
    (``min(max(..., lo), hi)`` -> ``max`` sent them all to their upper limits; without the fresh
    read or the loop they were sent back toward the goals from before the stall)."""
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 12, lambda k: {"jaw": 0.3, "neck_yaw": -0.3})   # moving
        sim_rig.chain.advance_to(sim_rig.chain.now + 0.15)                    # the host stalls
        gate.tick()
        (rec,) = gate.backend.watchdog_recoveries
        for s in RIG.servos:
            sv = sim_rig.chain.servo(s.id)
            assert abs(sv.get(Reg.GOAL_POSITION) - sv.get(Reg.PRESENT_POSITION)) <= 2, s.name


def test_keep_alive_right_after_a_frame_sends_nothing(sim_rig) -> None:
    """dx 501 (``_t_fed is not None and late`` -> ``or``): every tick re-sent all goals."""
    gate = _playing(sim_rig)
    try:
        sent = sim_rig.chain.stats.packets["SYNC_WRITE"]
        gate.backend.keep_alive()
        assert sim_rig.chain.stats.packets["SYNC_WRITE"] == sent
        sim_rig.chain.advance_to(sim_rig.chain.now + 1 / RIG.frame_rate)
        gate.backend.keep_alive()
        assert sim_rig.chain.stats.packets["SYNC_WRITE"] == sent + 1
    finally:
        gate.__exit__(None, None, None)


# --- nsa/live/output_process.py --------------------------------------------------------------
def test_sigterm_to_the_output_process_is_a_safe_stop_torque_off() -> None:
    """op 11 (the SIGTERM handler deleted): ``kill PID`` / systemd's stop / ``timeout`` killed the
    output process on the spot, leaving torque on (the Bus Watchdog only stops the servos);
    SIGTERM is a safe stop: the rig's safe state (torque off), then it exits and reports."""
    import os
    import signal
    import time

    import numpy as np

    from robot.simulated.pty import PtyChain
    from tests.robot.test_output_process import goal_chain, process_gate, put_frames, torque_all_off, wait_for

    chain = goal_chain(RIG)
    with PtyChain(chain, realtime=True) as pty:
        gate = process_gate(RIG, pty.path)
        with gate:
            out = gate.output
            out.start()
            put_frames(out, np.array([s.neutral for s in RIG.servos]) + 0.05, 20, fps=60)
            assert not torque_all_off(chain, RIG)
            os.kill(out.proc.pid, signal.SIGTERM)
            took = wait_for(lambda: torque_all_off(chain, RIG), 5.0)
            assert took is not None and took < 1.0, "SIGTERM left torque on"
            assert wait_for(lambda: not out.proc.is_alive(), 5.0) is not None
            out.poll_messages()
            assert out.report is not None and out.report["reason"] == "stop"
            assert out.report["torque_report"] is not None and len(out.report["torque_report"].confirmed) == 18


def test_a_frame_loop_that_only_checks_keeps_the_output_process_alive() -> None:
    """op 116 (the heartbeat in ``check`` deleted): between frames the loop only calls
    ``check()``; the output process took a loop that put nothing for its heartbeat timeout for a
    hung parent and stopped the show, torque off."""
    import time

    import numpy as np

    from robot.simulated.pty import PtyChain
    from tests.robot.test_output_process import goal_chain, process_gate, torque_all_off

    chain = goal_chain(RIG)
    with PtyChain(chain, realtime=True) as pty:
        gate = process_gate(RIG, pty.path, heartbeat_timeout_s=0.3)
        with gate:
            out = gate.output
            out.start()
            out.put(0, np.array([s.neutral for s in RIG.servos]))
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.0:
                out.check()
                time.sleep(0.01)
            assert out.proc.is_alive() and not torque_all_off(chain, RIG)
            out.poll_messages()
            assert out.report is None


def _hold_rig():
    return _with(safe_state="hold")


def test_a_parent_gone_silent_gets_torque_off_even_when_the_rigs_safe_state_holds() -> None:
    """op 213: "nobody is in control any more: torque off now, whatever the rig's safe state" --
    with safe_state hold the child left torque on after losing its parent."""
    import time

    import numpy as np

    from robot.simulated.pty import PtyChain
    from tests.robot.test_output_process import goal_chain, process_gate, torque_all_off, wait_for

    rig = _hold_rig()
    chain = goal_chain(rig)
    with PtyChain(chain, realtime=True) as pty:
        gate = process_gate(rig, pty.path, heartbeat_timeout_s=0.3)
        with gate:
            gate.output.start()
            for k in range(10):
                gate.output.put(k, np.array([s.neutral for s in rig.servos]))
                time.sleep(1 / 60)
            assert wait_for(lambda: torque_all_off(chain, rig), 3.0) is not None, "torque left on"


def test_a_fault_in_the_output_process_ends_in_the_rigs_safe_state_not_a_forced_torque_off() -> None:
    """op 212: the child's fault block deleted: a latched fault ended as "parent lost" (torque off
    whatever the rig says) instead of a fault stop, and the parent heard of it only at the end."""
    import time

    import numpy as np

    from robot.simulated.pty import PtyChain
    from tests.robot.test_output_process import goal_chain, process_gate, put_frames, wait_for

    rig = _hold_rig()
    chain = goal_chain(rig)
    with PtyChain(chain, realtime=True) as pty:
        gate = process_gate(rig, pty.path)
        with gate:
            out = gate.output
            out.start()
            put_frames(out, np.array([s.neutral for s in rig.servos]), 10, fps=60)
            chain.hardware_error(rig.servo("jaw").id, "input_voltage")   # fault_policy: hold
            assert wait_for(lambda: gate.fault is not None, 5.0) is not None
            assert gate.fault.kind == "input_voltage"
            assert wait_for(lambda: not out.proc.is_alive(), 5.0) is not None
            out.poll_messages()
            assert out.report["reason"] == "fault"
        assert all(chain.servo(s.id).torque for s in rig.servos), "the rig's safe state (hold) was not kept"
        assert gate.torque_on   # op 221: the last line must not say "torque off: it was never switched on"
