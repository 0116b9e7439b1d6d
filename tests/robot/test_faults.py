"""Faults at the wire, measured at the simulated bus: one silent servo never stalls the others'
goal stream; garbled replies, silence, hardware-error bits and a bus-wide failure are told apart
and reported as what they are; a lost servo that may go is played without and rejoins."""

from __future__ import annotations

import logging
import math

import pytest

from robot.dynamixel.backend import BUS_DOWN_S, REPROBE_S, SUSPECT_PROBES

FRAMES_AFTER = 120  # 2 s at 60 Hz
# frames for a bus gone silent to be a fault: BUS_DOWN_S of reads with no reply, and three more
_BUS_DOWN_FRAMES = math.ceil(BUS_DOWN_S * 60) + 3


def _wave(rig, k: int) -> dict[str, float]:
    return {s.name: (s.min + s.max) / 2 + 0.3 * (s.max - s.min) * math.sin(2 * math.pi * 0.7 * k / 60 + j)
            for j, s in enumerate(rig.servos)}


@pytest.mark.parametrize("servo", ["cheek_l", "jaw"])
def test_one_silent_servo_never_stalls_the_others_goal_stream(servo, sim_rig, rig) -> None:
    """cheek_l may go (the show goes on degraded), jaw may not (the head eases to neutral): in
    both cases every other servo's goals keep coming, the longest gap at most 2 frames."""
    period = 1.0 / rig.frame_rate
    sid = rig.servo(servo).id
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 30, lambda k: _wave(rig, k))
        sim_rig.chain.stats.reset_goal_gaps()
        sim_rig.chain.vanish(sid)
        sim_rig.frames(gate, FRAMES_AFTER, lambda k: _wave(rig, k + 30))
        gaps = {sv.name: sim_rig.chain.stats.max_goal_gap[sv.id] for sv in rig.servos if sv.id != sid}
        print(f"{servo} silent: longest gap in the others' goals {max(gaps.values()) * 1000:.1f} ms "
              f"(frame {period * 1000:.1f} ms)")
        assert max(gaps.values()) <= 2 * period + 1e-9, gaps
        assert sim_rig.overruns == 0
        if servo == "cheek_l":
            assert gate.mode == "running" and servo in gate.degraded
        else:
            assert gate.mode == "fault" and gate.fault.servo == "jaw" and gate.fault.action == "neutral"


def test_garbled_replies_are_reported_as_garbled_not_as_a_vanished_servo(sim_rig, rig) -> None:
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 10, lambda k: {})
        sim_rig.chain.corrupt_replies(7, 10_000)  # corner_l_pull: every reply fails its CRC
        sim_rig.frames(gate, 1 + SUSPECT_PROBES, lambda k: {})
        ev = gate.stats.faults[-1]
        assert ev.servo == "corner_l_pull" and "garbled (bad CRC" in ev.message and "gone" not in ev.message
        stats = gate.backend.bus.stats
        assert stats.corrupt[7] >= 1 + SUSPECT_PROBES and stats.timeouts[7] == 0
        assert not any(stats.corrupt[i] for i in sim_rig.chain.servos if i != 7)


def test_every_reply_garbled_is_a_bus_wide_failure_not_one_servo(sim_rig, rig) -> None:
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 10, lambda k: {})
        for i in sim_rig.chain.servos:
            sim_rig.chain.corrupt_replies(i, 10_000)
        t0 = sim_rig.chain.now
        sim_rig.frames(gate, _BUS_DOWN_FRAMES, lambda k: {})
        assert gate.mode == "fault" and gate.fault.servo is None
        assert gate.fault.time - t0 <= BUS_DOWN_S + 2 / rig.frame_rate
        assert "bus-wide failure" in gate.fault.message and "garbled" in gate.fault.message


def test_no_servo_answering_is_a_bus_wide_failure(sim_rig, rig) -> None:
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 10, lambda k: {})
        for i in sim_rig.chain.servos:
            sim_rig.chain.vanish(i)
        t0 = sim_rig.chain.now
        sim_rig.frames(gate, _BUS_DOWN_FRAMES, lambda k: {})
        assert gate.mode == "fault" and gate.fault.servo is None
        assert gate.fault.time - t0 <= BUS_DOWN_S + 2 / rig.frame_rate
        assert "bus-wide failure" in gate.fault.message and "no servo answers" in gate.fault.message
    assert gate.backend.torque_report.confirmed == ()


def test_a_status_with_the_hardware_error_bit_confirms_torque_off(sim_rig, rig, caplog) -> None:
    gate = sim_rig.gate()
    with caplog.at_level(logging.ERROR), gate:
        sim_rig.frames(gate, 10, lambda k: {"jaw": 0.2})
        sim_rig.chain.hardware_error(4, "overheating")
        sim_rig.frames(gate, 2, lambda k: {"jaw": 0.2})
        assert gate.fault.kind == "overheating" and gate.fault.action == "torque_off"
        assert gate.backend.bus.stats.alerts[4] >= 1
    assert gate.backend.torque_report.line() == "torque off: 18/18 servos confirmed"
    assert "did not confirm" not in caplog.text


def test_a_lost_servo_that_may_go_is_looked_for_and_rejoins_with_torque(sim_rig, rig, caplog) -> None:
    cheek = rig.servo("cheek_r").id
    gate = sim_rig.gate()
    with caplog.at_level(logging.WARNING), gate:
        sim_rig.frames(gate, 10, lambda k: _wave(rig, k))
        sim_rig.chain.vanish(cheek)
        sim_rig.frames(gate, 1 + SUSPECT_PROBES, lambda k: _wave(rig, k))
        assert "cheek_r" in gate.degraded
        sim_rig.chain.faults.vanished.discard(cheek)
        sim_rig.chain.servo(cheek).reboot()  # it was power-cycled: back with torque off
        sim_rig.frames(gate, int(REPROBE_S * rig.frame_rate) + 5, lambda k: _wave(rig, k))
        assert "cheek_r" not in gate.degraded and gate.mode == "running"
        assert sim_rig.chain.servo(cheek).torque
        assert "cheek_r (id 12) answers again" in caplog.text
        goal = bytes(sim_rig.chain.servo(cheek).mem[116:120])
        sim_rig.frames(gate, 10, lambda k: _wave(rig, k + 40))
        assert bytes(sim_rig.chain.servo(cheek).mem[116:120]) != goal  # it follows the show again
