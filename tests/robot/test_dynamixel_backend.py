"""DynamixelBackend over the real dynamixel_sdk, against the simulated chain (in-process fake
port, virtual time): 60 Hz with 18 servos at 1 Mbps, start-up checks, the SDK traps, and every
injected fault reaching the configured safe state."""

from __future__ import annotations

import dataclasses
import logging
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot.dynamixel.backend import SUSPECT_PROBES
from robot.dynamixel.budget import SYNC_WRITE_OVERHEAD, bus_budget
from robot.dynamixel.checks import latency_advice, usb_latency_timer_ms
from robot.dynamixel.tables import MODELS, OPERATING_MODES, Reg
from robot.dynamixel.units import ServoUnits
from robot.backend import Backend
from robot.config import load_rig
from robot.errors import CommError, RigConfigError, SafetyError, ServoFaultError

RIG = load_rig()
RIG_NAMES = RIG.servo_names


def rig_id(name: str) -> int:
    return RIG.servo(name).id


def _wave(rig, k: int) -> dict[str, float]:
    """A smooth target inside every servo's limits, different per servo."""
    out = {}
    for j, s in enumerate(rig.servos):
        mid, amp = (s.min + s.max) / 2, (s.max - s.min) / 2 * 0.8
        out[s.name] = mid + amp * math.sin(2 * math.pi * 0.7 * k / rig.frame_rate + j)
    return out


def _servo_rad(sim, name: str) -> float:
    s = sim.rig.servo(name)
    return ServoUnits.for_servo(s, MODELS[s.model]).to_rad(sim.chain.servo(s.id).get(Reg.PRESENT_POSITION))


def test_real_sdk_drives_18_servos_at_60hz_at_1mbps(sim_rig, rig) -> None:
    assert len(rig.servos) >= 16 and rig.bus.baudrate == 1_000_000 and rig.frame_rate == 60
    gate = sim_rig.gate()
    with gate:
        sent = sim_rig.frames(gate, 180, lambda k: _wave(rig, k))
    assert sim_rig.overruns == 0
    period = 1 / rig.frame_rate
    worst = max(sim_rig.bus_time)
    print(f"bus time per frame: mean {np.mean(sim_rig.bus_time) * 1e3:.2f} ms, worst {worst * 1e3:.2f} ms "
          f"of {period * 1e3:.2f} ms")
    assert worst < period
    assert sim_rig.chain.stats.packets["SYNC_WRITE"] >= 180  # one group write per frame
    # the servos followed what the gate sent (tracking error of a few ticks at most)
    for name in rig.servo_names:
        assert abs(_servo_rad(sim_rig, name) - sent[-1][name]) < 0.05, name
    assert not any(s.torque for s in sim_rig.chain.servos.values())  # safe state on exit


def test_dynamixel_backend_is_a_backend(sim_rig) -> None:
    assert isinstance(sim_rig.backend(), Backend)


def test_bus_budget_report_and_refusal(rig) -> None:
    n = len(rig.servos)
    rows = {b: bus_budget(rig, b, latency_ms=1.0) for b in (57_600, 1_000_000, 4_000_000)}
    for b, budget in rows.items():
        write = budget.transfers[0]
        assert write.tx_bytes == SYNC_WRITE_OVERHEAD + 5 * n
        assert budget.worst_cycle_ms > budget.mean_cycle_ms > 0
        print(budget.row())
    assert rows[4_000_000].worst_cycle_ms < rows[1_000_000].worst_cycle_ms < rows[57_600].worst_cycle_ms
    rows[1_000_000].check()
    rows[4_000_000].check()
    with pytest.raises(SafetyError, match=r"18 servos at 60 Hz need .* ms per cycle at 57600 baud.*raise the baud"):
        rows[57_600].check()
    # the goal write alone: (14 + 5*18) bytes * 10 bits at 57600 baud = 18.06 ms > 16.67 ms
    assert rows[57_600].transfers[0].wire_s(57_600, 0, 1.0) * 1e3 == pytest.approx(104 * 10 / 57.6, rel=1e-9)


def test_connect_refuses_a_bus_that_cannot_carry_the_frame_rate(make_sim_rig, rig) -> None:
    slow = dataclasses.replace(rig, bus=dataclasses.replace(rig.bus, baudrate=57_600))
    sim = make_sim_rig(rig=slow)
    with pytest.raises(SafetyError, match="57600 baud"):
        sim.backend().connect()
    assert not sim.port.is_open


def test_model_numbers_are_checked_at_connect(sim_rig) -> None:
    sim_rig.chain.servo(4).set(Reg.MODEL_NUMBER, MODELS["XL330-M288"].model_number)
    with pytest.raises(RigConfigError, match=r"servo 'jaw'.model: the rig says XM430-W350 .* answers model number "
                                             r"1200 \(XL330-M288\)"):
        sim_rig.backend().connect()


def test_a_missing_servo_at_connect_is_named(sim_rig) -> None:
    sim_rig.chain.vanish(5)
    with pytest.raises(CommError, match=r"upper_lip \(id 5\) did not answer PING at 1000000 baud"):
        sim_rig.backend().connect()


def test_a_servo_whose_ping_replies_come_late_at_connect_is_waited_for(sim_rig, caplog) -> None:
    """A loaded host's tty layer hands a servo's replies over late (PING round trips up to 137 ms
    beside two CPU hogs, session 28): neck_pitch's next three PING replies come 150 ms late. Its
    two tries time out; connect used to refuse the start ("neck_pitch (id 1) did not answer PING")
    with every servo there. Now a servo that missed while others answered gets one more PING,
    waited for up to CONNECT_REPLY_WAIT_S; one that is not there still fails, 0.5 s later."""
    import logging

    from robot.dynamixel.backend import CONNECT_REPLY_WAIT_S

    caplog.set_level(logging.INFO)
    sim_rig.chain.delay_replies(1, 0.150, count=3)
    t0 = sim_rig.chain.now
    backend = sim_rig.backend()
    backend.connect()
    try:
        assert backend.connected and "neck_pitch" not in backend.absent
        assert "servo neck_pitch (id 1) answered PING only when waited for up to 500 ms" in caplog.text
        assert sim_rig.chain.now - t0 < 1.0
    finally:
        backend.close()
    # not there: the same error as before, after the one long wait
    sim_rig.chain.vanish(5)
    t0 = sim_rig.chain.now
    with pytest.raises(CommError, match=r"upper_lip \(id 5\) did not answer PING at 1000000 baud"):
        sim_rig.backend().connect()
    assert CONNECT_REPLY_WAIT_S <= sim_rig.chain.now - t0 < CONNECT_REPLY_WAIT_S + 0.5


def test_late_replies_to_the_connect_checks_are_waited_for(sim_rig) -> None:
    """The same late tty layer after the PINGs: corner_l_pull's replies to its start-up reads come
    150 ms late (3 of them). Its 3 tries of 'read min_position_limit' timed out and the start was
    refused ("no status packet after 3 tries") with every servo there; connect now waits for each
    reply up to CONNECT_REPLY_WAIT_S, and the run after it keeps the frame's own timeouts."""
    from robot.dynamixel.backend import CONNECT_REPLY_WAIT_S
    from robot.simulated.protocol import READ

    chain, sid = sim_rig.chain, 7
    handle, armed = chain._handle, [True]

    def late_after_the_pings(pkt):
        if armed and pkt.instruction == READ and pkt.id == sid:
            armed.clear()
            chain.faults.late[sid] += 3          # (in the chain's lock: not delay_replies)
            chain.faults.late_s[sid] = 0.150
        return handle(pkt)

    chain._handle = late_after_the_pings
    backend = sim_rig.backend()
    backend.connect()
    try:
        assert backend.connected and not armed and chain.faults.late[sid] == 0
        assert backend.bus.port.min_timeout_ms == 0.0 < CONNECT_REPLY_WAIT_S   # (the run's own timeouts)
    finally:
        backend.close()


def test_wrong_baud_gets_advice_with_the_right_one(make_sim_rig) -> None:
    sim = make_sim_rig(baudrate=57_600)  # the servos are at 57600, the rig says 1 M
    with pytest.raises(CommError, match=r"servos answer at 57600 baud: set \[bus\].baudrate = 57600") as e:
        sim.backend().connect()
    assert "--baud" not in str(e.value)  # replay and live, which connect this way, take no --baud


def test_return_delay_time_is_advised_and_fixed_only_on_the_flag(make_sim_rig, caplog) -> None:
    sim = make_sim_rig(return_delay_us=500)
    be = sim.backend()
    with caplog.at_level(logging.WARNING, logger="robot.dynamixel.backend"):
        be.connect()
    rdt = [a for a in be.advice if a.field == "return_delay_time"]
    assert len(rdt) == 18 and "Return Delay Time is 500 us" in rdt[0].message
    # logged as one line naming the servos, not 18 near-identical lines
    said = [r.getMessage() for r in caplog.records if "Return Delay Time" in r.getMessage()]
    assert len(said) == 1, said
    assert said[0].startswith("18 servos (" + ", ".join(s.name for s in sim.rig.servos) + "): Return Delay Time "
                              "is 500 us, the rig expects 0 us"), said
    assert sim.chain.servo(1).get(Reg.RETURN_DELAY_TIME) == 250
    be.close()
    be = sim.backend(write_eeprom=True)
    be.connect()
    assert not [a for a in be.advice if a.field == "return_delay_time"]
    assert all(s.get(Reg.RETURN_DELAY_TIME) == 0 for s in sim.chain.servos.values())
    lo, hi = be.tick_limits["jaw"]
    jaw = sim.chain.servo(4)
    assert jaw.get(Reg.MIN_POSITION_LIMIT) <= lo and jaw.get(Reg.MAX_POSITION_LIMIT) >= hi
    assert jaw.get(Reg.MAX_POSITION_LIMIT) - jaw.get(Reg.MIN_POSITION_LIMIT) < 4095  # written, not default
    be.close()


def test_wrong_operating_mode_is_refused_without_the_flag(make_sim_rig) -> None:
    sim = make_sim_rig(operating_mode=OPERATING_MODES["velocity"])
    with pytest.raises(ServoFaultError, match=r"neck_pitch \(id 1\): Operating Mode is 1, the rig needs 3"):
        sim.backend().connect()
    be = sim.backend(write_eeprom=True)
    be.connect()
    assert all(s.get(Reg.OPERATING_MODE) == 3 for s in sim.chain.servos.values())


def test_usb_latency_timer_is_read_and_advised(tmp_path) -> None:
    d = tmp_path / "bus" / "usb-serial" / "devices" / "ttyUSB7"
    d.mkdir(parents=True)
    (d / "latency_timer").write_text("16\n")
    assert usb_latency_timer_ms("/dev/ttyUSB7", tmp_path) == 16.0
    advice = latency_advice("/dev/ttyUSB7", 16.0, tmp_path)
    assert advice is not None and "16 ms" in advice.message and "echo 1 | sudo tee" in advice.message
    assert latency_advice("/dev/ttyUSB7", 1.0, tmp_path) is None
    assert usb_latency_timer_ms("/dev/pts/3", tmp_path) is None  # a pty has no latency timer


def test_enable_torque_holds_the_present_pose(sim_rig) -> None:
    jaw = sim_rig.chain.servo(4)
    jaw.set(Reg.GOAL_POSITION, 2300)  # a stale goal from an earlier session
    be = sim_rig.backend()
    be.connect()
    be.enable_torque()
    sim_rig.chain.advance_to(sim_rig.chain.now + 0.5)
    assert abs(sim_rig.chain.servo(4).pos - jaw.get(Reg.PRESENT_POSITION)) <= 1
    assert sim_rig.chain.servo(4).get(Reg.GOAL_POSITION) != 2300
    be.disable_torque()
    assert not any(s.torque for s in sim_rig.chain.servos.values())


def test_a_port_exception_mid_transfer_is_recovered(sim_rig, caplog) -> None:
    be = sim_rig.backend()
    be.connect()
    sim_rig.port.ser.fail_writes = 1
    with pytest.raises(CommError, match="the serial port failed .*Input/output error.*whole bus") as e:
        be.write_targets({"jaw": 0.1})
    assert isinstance(e.value.__cause__, OSError)
    assert e.value.cause == "port" and e.value.servo is None  # the port, not one servo
    assert be.bus.stats.port_failures == 1
    assert sim_rig.port.is_using is False  # the SDK would have left it True: "port busy" forever
    be.write_targets({"jaw": 0.1})  # works again
    assert be.bus.stats.port_recoveries >= 1


def test_transient_drops_and_corrupt_replies_are_not_faults(sim_rig) -> None:
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 10, lambda k: {"jaw": 0.1})
        sim_rig.chain.drop_replies(4)
        sim_rig.chain.corrupt_replies(7)
        sim_rig.frames(gate, 12, lambda k: {"jaw": 0.1})
        assert gate.mode == "running" and gate.fault is None
        assert gate.backend.bus.stats.missing_replies >= 2
    assert sim_rig.chain.stats.dropped == 1 and sim_rig.chain.stats.corrupted == 1


def _every_frame(rig):
    """The rig with state read every frame, so detection itself takes one cycle."""
    rates = {**rig.bus.state_rate_hz, "position": rig.frame_rate}
    return dataclasses.replace(rig, bus=dataclasses.replace(rig.bus, state_rate_hz=rates))


@pytest.mark.parametrize("fault", ["overheating", "overload", "electrical_shock", "encoder", "input_voltage",
                                   "vanish"])
def test_every_injected_fault_reaches_the_safe_state_within_its_cycles(fault, make_sim_rig, rig, caplog) -> None:
    fast = _every_frame(rig)
    sim = make_sim_rig(rig=fast)
    gate = sim.gate()
    kind = "comm" if fault == "vanish" else fault
    action = rig.safety.fault_policy[kind]
    with caplog.at_level(logging.ERROR, logger="robot.safety"), gate:
        sim.frames(gate, 30, lambda k: {"jaw": 0.3})
        if fault == "vanish":
            sim.chain.vanish(4)
        else:
            sim.chain.hardware_error(4, fault)
        # a hardware error shows in the next status packet: one cycle; a silent servo is isolated
        # at once and declared gone after SUSPECT_PROBES single PINGs, one per frame
        cycles = 1 + SUSPECT_PROBES if fault == "vanish" else 1
        sim.frames(gate, cycles, lambda k: {"jaw": 0.1, "lid_l": 0.6})
        assert gate.mode == "fault", f"{fault}: not in the safe state after {cycles} cycle(s)"
        assert gate.fault.kind == kind and gate.fault.servo == "jaw" and gate.fault.action == action
        assert "jaw" in gate.fault.message and "id 4" in gate.fault.message
        msgs = [r.getMessage() for r in caplog.records]
        assert any(kind in m and "jaw" in m for m in msgs), msgs
        torque = {i: s.torque for i, s in sim.chain.servos.items()}
        if action == "torque_off":
            assert not any(torque.values())
        elif action == "hold":
            sim.frames(gate, 5, lambda k: {"jaw": 0.1, "lid_l": 0.6})
            assert all(v for i, v in torque.items() if i != 4)  # the others keep their pose
            goals = {i: s.get(Reg.GOAL_POSITION) for i, s in sim.chain.servos.items()}
            sim.frames(gate, 5, lambda k: {"jaw": 0.1, "lid_l": 0.9})
            # nothing new goes out: every goal register stays as it was
            assert {i: s.get(Reg.GOAL_POSITION) for i, s in sim.chain.servos.items()} == goals
        else:  # neutral: the others ease toward neutral
            sim.frames(gate, 120, lambda k: {"jaw": 0.1, "lid_l": 0.6})
            lid = rig.servo("lid_l")
            assert abs(_servo_rad(sim, "lid_l") - lid.neutral) < 0.01
            assert all(s.torque for i, s in sim.chain.servos.items() if i != 4)
    # safe_state on exit, on every servo that can still hear the bus
    assert not any(s.torque for i, s in sim.chain.servos.items() if not (fault == "vanish" and i == 4))


def test_an_absent_servo_is_diagnosed_without_stalling_and_then_looked_for_once_a_second(make_sim_rig) -> None:
    sim = make_sim_rig()
    be = sim.backend()
    gate = sim.gate(be)
    period = 1.0 / sim.rig.frame_rate
    with gate:
        sim.frames(gate, 6, lambda k: {})
        healthy = max(sim.bus_time)
        sim.bus_time.clear()
        sim.chain.vanish(9)
        sim.frames(gate, 1 + SUSPECT_PROBES, lambda k: {})
        assert "corner_r_pull" in be.absent
        # corner_r_pull may go (safety.continue_without): the show goes on, degraded
        assert gate.fault is None and gate.mode == "running" and "corner_r_pull" in gate.degraded
        assert gate.stats.faults[-1].servo == "corner_r_pull" and gate.stats.faults[-1].action == "continue"
        # each of those frames waited one reply timeout at most (the group read, then one PING)
        assert max(sim.bus_time) <= healthy + be._reply_timeout_s() + 1e-3 and sim.overruns == 0
        before, pings = be.bus.stats.missing_replies, sim.chain.stats.packets["PING"]
        sim.bus_time.clear()
        sim.frames(gate, 30, lambda k: {})
        assert be.bus.stats.missing_replies == before  # it is no longer in the group reads
        # looked for again once a second (30 frames = 0.5 s): one PING at most (counted at the
        # chain: a frame's bus time no longer tells, two of these 30 read the Bus Watchdog too)
        assert sim.chain.stats.packets["PING"] - pings <= 1
        assert sim.overruns == 0 and max(sim.bus_time) < period
        assert "corner_r_pull" not in be.read_state()


def test_torque_is_off_on_the_servos_after_a_crash_mid_playback(sim_rig, rig) -> None:
    gate = sim_rig.gate()
    with pytest.raises(ZeroDivisionError):
        with gate:
            for k in range(200):
                sim_rig.frames(gate, 1, lambda _: _wave(rig, k))
                assert all(s.torque for s in sim_rig.chain.servos.values())
                if k == 90:
                    1 / 0
    assert not any(s.torque for s in sim_rig.chain.servos.values())
    assert not sim_rig.port.is_open


def test_units_round_trip_with_direction_and_calibration(rig) -> None:
    for s in rig.servos:
        spec = MODELS[s.model]
        for neutral_tick in (None, 1900, 2200):
            u = ServoUnits.for_servo(s, spec, neutral_tick)
            if neutral_tick is not None:
                assert u.to_ticks(s.neutral) == neutral_tick
            for q in np.linspace(s.min, s.max, 7):
                assert abs(u.to_rad(u.to_ticks(q)) - q) <= 0.5 / spec.ticks_per_rad + 1e-12
            assert (u.to_ticks(s.max) - u.to_ticks(s.min)) * s.direction > 0


_any_target = st.dictionaries(st.sampled_from(RIG_NAMES), st.floats(-4, 4, allow_nan=False), max_size=6)


@given(frames=st.lists(_any_target, min_size=1, max_size=30))
@settings(derandomize=True, max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                                  HealthCheck.function_scoped_fixture])
def test_property_no_goal_on_the_wire_leaves_the_rig_range(frames, make_sim_rig) -> None:
    sim = make_sim_rig()
    be = sim.backend()
    gate = sim.gate(be)
    seen = {i: [] for i in sim.chain.servos}
    with gate:
        for f in frames:
            sim.frames(gate, 1, lambda k: f)
            for i, s in sim.chain.servos.items():
                seen[i].append(s.get(Reg.GOAL_POSITION))
    for name, (lo, hi) in be.tick_limits.items():
        sid = rig_id(name)
        assert all(lo <= g <= hi for g in seen[sid]), name
        steps = np.abs(np.diff(seen[sid]))
        spec = MODELS[RIG.servo(name).model]
        # one frame's velocity cap in ticks, plus rounding to whole ticks
        assert np.all(steps <= RIG.servo(name).max_speed / RIG.frame_rate * spec.ticks_per_rad + 1.0), name


def test_torque_off_is_confirmed_and_an_unreachable_servo_is_named(sim_rig, caplog) -> None:
    gate = sim_rig.gate()
    with caplog.at_level(logging.ERROR), gate:
        sim_rig.frames(gate, 5, lambda k: {"jaw": 0.2})
        sim_rig.chain.vanish(18, at=sim_rig.chain.now)  # gone between two reads
    msgs = " ".join(r.getMessage() for r in caplog.records)
    assert "did not confirm it for servo lid_r (id 18)" in msgs and "power them off" in msgs
    report = gate.backend.torque_report
    assert report.unconfirmed == ("lid_r",) and len(report.confirmed) == 17
    assert report.line().startswith("torque off: 17/18 servos confirmed; not confirmed: lid_r")
    assert not any(s.torque for i, s in sim_rig.chain.servos.items() if i != 18)


def test_a_servo_in_hardware_error_at_start_refuses_the_start_and_never_gets_torque(sim_rig) -> None:
    sim_rig.chain.hardware_error(4, "overload")
    with pytest.raises(ServoFaultError, match=r"jaw \(id 4\): hardware error overload .*reboot --id 4") as e:
        with sim_rig.gate():
            pass
    assert e.value.kind == "overload" and e.value.servo == "jaw"
    assert not any(s.torque for s in sim_rig.chain.servos.values())
    assert not sim_rig.port.is_open
