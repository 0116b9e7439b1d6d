"""The Bus Watchdog (X series, address 98): the simulated servo follows the e-Manual, the backend
arms it at connect, feeds it with the goal stream, clears it on a clean stop and recovers after
it fired; and a closed port mid-run leaves every servo stopped within the watchdog time."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler

from robot.dynamixel.backend import bus_watchdog_units
from robot.dynamixel.tables import BUS_WATCHDOG_FIRED, MODELS, Reg
from robot.simulated.chain import SimChain
from robot.simulated.fakeport import FakePortHandler
from robot.simulated.protocol import ERR_ACCESS, ERR_DATA_RANGE
from robot.simulated.servo import SimServo

PH = PacketHandler(2.0)
WD, GOAL, TORQUE, PRESENT = 98, 116, 64, 132


@pytest.fixture
def one_servo():
    chain = SimChain([SimServo(1, MODELS["XL330-M288"])])
    port = FakePortHandler(chain)
    assert port.openPort()
    return chain, port


def test_the_simulated_watchdog_follows_the_e_manual(one_servo) -> None:
    chain, port = one_servo
    servo = chain.servos[1]
    assert PH.write1ByteTxRx(port, 1, WD, 128) == (COMM_SUCCESS, ERR_DATA_RANGE)  # 1..127 (x 20 ms)
    assert PH.write1ByteTxRx(port, 1, WD, 5) == (COMM_SUCCESS, 0)                 # 100 ms
    chain.advance_to(chain.now + 1.0)  # torque off: the watchdog does not count
    assert PH.read1ByteTxRx(port, 1, WD)[0] == 5
    assert PH.write1ByteTxRx(port, 1, TORQUE, 1) == (COMM_SUCCESS, 0)
    t_last = chain.now  # the last packet reaches the servo now
    assert PH.write4ByteTxRx(port, 1, GOAL, 3000) == (COMM_SUCCESS, 0)
    chain.advance_to(t_last + 0.099)
    assert not chain.servo(1).watchdog_fired  # fed 99 ms ago: still running, moving
    chain.advance_to(t_last + 0.2)
    s = chain.servo(1)
    assert s.watchdog_fired and s.watchdog_fired_at == pytest.approx(t_last + 0.1, abs=1e-6)
    stopped_at = s.get(Reg.PRESENT_POSITION)
    assert 2048 < stopped_at < 3000 and s.get(Reg.GOAL_POSITION) != 3000  # it stopped on the way
    assert s.torque  # torque stays as it was
    # "Profile Acceleration(108) and Profile Velocity(112) are applied as 0" (read as: they read 0)
    assert s.get(Reg.PROFILE_VELOCITY) == 0 and s.get(Reg.PROFILE_ACCELERATION) == 0
    chain.advance_to(chain.now + 0.5)
    assert abs(chain.servo(1).get(Reg.PRESENT_POSITION) - stopped_at) <= 40  # it only braked
    assert PH.read1ByteTxRx(port, 1, WD)[0] == BUS_WATCHDOG_FIRED
    # goals are read-only until the host writes 0; a new value does not clear it
    # (the e-Manual, address 98: "the Status Packet will send the Data Range Error")
    assert PH.write4ByteTxRx(port, 1, GOAL, 2048) == (COMM_SUCCESS, ERR_DATA_RANGE)
    assert PH.write1ByteTxRx(port, 1, WD, 5) == (COMM_SUCCESS, ERR_ACCESS)
    assert PH.write1ByteTxRx(port, 1, WD, 0) == (COMM_SUCCESS, 0)
    assert PH.write4ByteTxRx(port, 1, GOAL, 2048) == (COMM_SUCCESS, 0)
    assert servo.get(Reg.GOAL_POSITION) == 2048
    # any instruction packet feeds it: PINGs every 60 ms keep it from firing
    assert PH.write1ByteTxRx(port, 1, WD, 5) == (COMM_SUCCESS, 0)
    for _ in range(20):
        chain.advance_to(chain.now + 0.06)
        assert PH.ping(port, 1)[1] == COMM_SUCCESS
    assert not chain.servo(1).watchdog_fired
    # a REBOOT brings RAM back: watchdog off, torque off
    PH.reboot(port, 1)
    assert chain.servo(1).get(Reg.BUS_WATCHDOG) == 0 and not chain.servo(1).torque


def test_armed_at_connect_fed_by_the_goal_stream_cleared_on_a_clean_stop(sim_rig, rig) -> None:
    units = bus_watchdog_units(rig.safety.bus_watchdog_ms)
    assert units * 20 == rig.safety.bus_watchdog_ms <= 100
    gate = sim_rig.gate()
    with gate:
        assert all(s.get(Reg.BUS_WATCHDOG) == units for s in sim_rig.chain.servos.values())
        sim_rig.frames(gate, 120, lambda k: {"jaw": 0.2 * math.sin(k / 10)})  # 2 s of goals
        assert not any(s.watchdog_fired for s in sim_rig.chain.servos.values())
        # the gate holds (no new target) for less than its own watchdog: tick() keeps the bus fed
        for _ in range(12):
            sim_rig.sleep(1 / rig.frame_rate)
            gate.tick()
        assert not any(s.watchdog_fired for s in sim_rig.chain.servos.values())
    assert all(s.get(Reg.BUS_WATCHDOG) == 0 and not s.torque for s in sim_rig.chain.servos.values())
    assert gate.backend.torque_report.line() == "torque off: 18/18 servos confirmed"


def test_after_the_host_stalls_the_stopped_servos_are_cleared_and_rearmed(sim_rig, rig, caplog) -> None:
    gate = sim_rig.gate()
    jaw = rig.servo("jaw").id
    with gate:
        sim_rig.frames(gate, 30, lambda k: {"jaw": 0.3})
        sim_rig.sleep(0.3)  # the host stalls (a swap storm, a debugger): no packet for 300 ms
        assert all(sim_rig.chain.servo(i).watchdog_fired for i in sim_rig.chain.servos)
        sim_rig.frames(gate, 1, lambda k: {"jaw": 0.3})
        rec = gate.backend.watchdog_recoveries
        assert len(rec) == 1 and len(rec[0]["servos"]) == 18 and rec[0]["silent_ms"] >= 300
        assert "bus watchdog: 18 servo(s)" in caplog.text and "re-armed" in caplog.text
        assert not any(s.watchdog_fired for s in sim_rig.chain.servos.values())
        assert all(s.get(Reg.PROFILE_VELOCITY) > 0 for s in sim_rig.chain.servos.values())  # written again
        units = gate.backend.watchdog_units
        assert all(s.get(Reg.BUS_WATCHDOG) == units for s in sim_rig.chain.servos.values())
        before = sim_rig.chain.servo(jaw).get(Reg.GOAL_POSITION)
        sim_rig.frames(gate, 30, lambda k: {"jaw": -0.1})
        assert sim_rig.chain.servo(jaw).get(Reg.GOAL_POSITION) != before  # goals are taken again
        assert gate.mode == "running" and gate.fault is None


def _with_check_rate(rig, hz: float):
    """The rig with the backend's read of address 98 at ``hz``."""
    return dataclasses.replace(rig, bus=dataclasses.replace(
        rig.bus, state_rate_hz={**rig.bus.state_rate_hz, "watchdog": hz}))


def _sweep_and_goals(rig, chain):
    names = [s.name for s in rig.servos]
    lo, hi = np.array([s.min for s in rig.servos]), np.array([s.max for s in rig.servos])
    cap = np.array([s.max_speed for s in rig.servos]) / rig.frame_rate + 1.5 * 2 * math.pi / 4096

    def sweep(k: int) -> dict[str, float]:  # limit to limit at full speed
        return dict(zip(names, (hi if (k // 40) % 2 == 0 else lo).tolist()))

    def goals(backend) -> np.ndarray:
        return np.array([backend.units[s.name].to_rad(chain.servo(s.id).get(Reg.GOAL_POSITION))
                         for s in rig.servos])

    return sweep, goals, cap, hi


def test_servos_stopped_while_the_host_kept_sending_go_on_from_where_they_stopped(make_sim_rig, rig) -> None:
    """The servos' watchdogs fire while the host sees no gap of its own (a loaded pty's tty worker
    handed them 100 ms of packets late: the output process's limits-and-caps test under two CPU
    hogs, 5 of 25 runs): their goals refuse the writes while the gate's commands go on, and the
    host's recovery (after its own next stall) set each goal to where it stopped, then wrote the
    gate's command stepped from where that servo was never going: 17 speed caps in one write.
    Now every goal from the recovery on is within one frame's cap of the one before. (The read
    of address 98 is slowed to once in 100 s here, so that the host's own stall finds them.)"""
    sim_rig = make_sim_rig(rig=_with_check_rate(rig, 0.01))
    sweep, goals, cap, hi = _sweep_and_goals(rig, sim_rig.chain)
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 60, sweep)
        sim_rig.chain.fire_watchdogs()
        frozen = goals(gate.backend)
        sim_rig.frames(gate, 20, lambda k: sweep(k + 60))
        assert np.array_equal(goals(gate.backend), frozen)       # refused: the host did not know
        assert gate.backend.watchdog_recoveries == []
        sim_rig.sleep(0.12)                           # the host's own stall: now it looks
        seen = [frozen]
        for k in range(30):
            sim_rig.frames(gate, 1, lambda _: sweep(k + 80))
            seen.append(goals(gate.backend))
        assert len(gate.backend.watchdog_recoveries) == 1 and gate.fault is None
        assert gate.backend.watchdog_recoveries[0]["found"] == "host_silent"
    step = np.abs(np.diff(np.array(seen), axis=0))
    assert np.all(step <= cap), f"a goal jumped {np.max(step / cap):.1f} speed caps after the recovery"
    # and it plays on from there: every servo went toward its new target (hi), or reached it
    assert np.all((np.abs(seen[-1] - hi) < np.abs(frozen - hi) - cap) | (np.abs(seen[-1] - hi) <= cap))


@pytest.mark.parametrize("frames_before", [0, 7, 14])
def test_servos_stopped_while_the_host_kept_sending_are_found_by_the_host_itself(sim_rig, rig, caplog,
                                                                                  frames_before) -> None:
    """The same stop, and the host never stalls: until session 28 the head stood still, torque on,
    goals refused, with no error, for as long as the host kept up (its recovery looked only after
    a silence of its own). The backend now reads every servo's Bus Watchdog (address 98) at
    WATCHDOG_CHECK_HZ: the head moves again within one check period and two frames, at most
    one speed cap per write from where each servo stopped, with one warning that says so.
    (``frames_before``: where in the check's period the servos stop.)"""
    from robot.config import WATCHDOG_CHECK_HZ

    sweep, goals, cap, hi = _sweep_and_goals(rig, sim_rig.chain)
    bound_frames = math.ceil(rig.frame_rate / WATCHDOG_CHECK_HZ) + 2
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 60 + frames_before, sweep)
        profile = {i: s.get(Reg.PROFILE_VELOCITY) for i, s in sim_rig.chain.servos.items()}
        assert min(profile.values()) > 0   # the speed backstop connect wrote
        sim_rig.chain.fire_watchdogs()
        t_fired = sim_rig.chain.now
        frozen = goals(gate.backend)
        seen, moved_at = [frozen], None
        for k in range(3 * bound_frames):
            sim_rig.frames(gate, 1, lambda _: sweep(0))   # every servo back toward hi
            seen.append(goals(gate.backend))
            if moved_at is None and not np.array_equal(seen[-1], frozen):
                moved_at = k + 1
        assert moved_at is not None, "the head stood still: the host never found that its servos had stopped"
        assert moved_at <= bound_frames, f"the head moved again after {moved_at} frames (bound {bound_frames})"
        rec = gate.backend.watchdog_recoveries
        assert len(rec) == 1 and rec[0]["found"] == "check" and len(rec[0]["servos"]) == 18, rec
        assert rec[0]["time"] - t_fired <= 1.0 / WATCHDOG_CHECK_HZ + 1.0 / rig.frame_rate
        assert rec[0]["silent_ms"] < 0.8 * rig.safety.bus_watchdog_ms   # the host never fell silent
        assert caplog.text.count("bus watchdog:") == 1 and "though this host sent" in caplog.text
        assert gate.fault is None and not any(s.watchdog_fired for s in sim_rig.chain.servos.values())
        # the stop zeroed each Profile Velocity; the recovery wrote it again
        assert {i: s.get(Reg.PROFILE_VELOCITY) for i, s in sim_rig.chain.servos.items()} == profile
    step = np.abs(np.diff(np.array(seen), axis=0))
    assert np.all(step <= cap), f"a goal jumped {np.max(step / cap):.1f} speed caps after the recovery"
    assert np.all((np.abs(seen[-1] - hi) < np.abs(frozen - hi) - cap) | (np.abs(seen[-1] - hi) <= cap))


def test_a_stopped_servo_whose_position_does_not_come_stays_stopped_until_it_is_read(sim_rig, rig) -> None:
    """The check finds every servo stopped, and the jaw's reply to the recovery's position read is
    lost. The recovery used to clear every watchdog with one broadcast first: the jaw, with no
    goal set where it stopped, took the next goal write, stepped from where the gate had been
    going while it stood. Now only servos whose position came are cleared; the jaw stays stopped
    (goals refused) until a later look reads it, and no write is over the speed cap."""
    from robot.simulated.protocol import SYNC_READ

    sweep, goals, cap, hi = _sweep_and_goals(rig, sim_rig.chain)
    chain, jaw = sim_rig.chain, rig.servo("jaw").id
    handle, armed = chain._handle, []

    def lose_the_jaws_next_reply(pkt):
        out = handle(pkt)
        if armed and pkt.instruction == SYNC_READ and int.from_bytes(pkt.params[0:2], "little") == 98:
            armed.clear()
            chain.faults.drop[jaw] += 1   # (in the chain's lock: not drop_replies) the recovery's read
        return out

    chain._handle = lose_the_jaws_next_reply
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 60, sweep)
        chain.fire_watchdogs()
        armed.append(True)
        seen = [goals(gate.backend)]
        for _ in range(90):
            sim_rig.frames(gate, 1, lambda _: sweep(0))
            seen.append(goals(gate.backend))
        assert not armed and chain.stats.dropped == 1
        step = np.abs(np.diff(np.array(seen), axis=0))
        assert np.all(step <= cap), f"a goal jumped {np.max(step / cap):.1f} speed caps after the recovery"
        recs = gate.backend.watchdog_recoveries
        assert "jaw" not in recs[0]["servos"] and len(recs[0]["servos"]) == 17, recs
        assert any("jaw" in r["servos"] for r in recs[1:]), recs   # a later look read it
        assert gate.fault is None and not any(s.watchdog_fired for s in chain.servos.values())


def test_a_stop_found_by_the_check_after_a_host_silence_says_the_host_was_silent(sim_rig, rig, caplog) -> None:
    """The host falls silent for ~85 ms (its own look finds nothing: the watchdog is 100 ms), then
    the servos fire: the check's warning must not say the host kept sending."""
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 20, lambda k: {"jaw": 0.2})
        sim_rig.sleep(0.075)   # + the rest of the last frame's period: 80-100 ms without a packet
        sim_rig.frames(gate, 1, lambda k: {"jaw": 0.2})
        assert gate.backend.watchdog_recoveries == []
        sim_rig.chain.fire_watchdogs()
        sim_rig.frames(gate, 20, lambda k: {"jaw": 0.2})
    (rec,) = gate.backend.watchdog_recoveries
    assert rec["found"] == "check" and 80.0 <= rec["silent_ms"] < 100.0, rec
    assert f"this host was silent for up to {rec['silent_ms']:.0f} ms" in caplog.text
    assert "though this host sent" not in caplog.text


def test_a_watchdog_left_fired_by_a_killed_run_is_cleared_at_connect(sim_rig) -> None:
    for s in sim_rig.chain.servos.values():
        s.set(Reg.BUS_WATCHDOG, BUS_WATCHDOG_FIRED)
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 20, lambda k: {"jaw": 0.2})
        assert sim_rig.chain.servo(4).get(Reg.GOAL_POSITION) != 0
        assert gate.fault is None
    assert not any(s.torque for s in sim_rig.chain.servos.values())


@pytest.mark.parametrize("latency_ms", [2.0, 4.0])
def test_a_restart_after_a_kill_with_torque_left_on_starts_on_a_slow_bus(sim_rig, rig, latency_ms) -> None:
    """What a SIGKILLed run leaves: every servo FIRED and torque ON. Connect used to arm each
    servo's watchdog inside the per-servo setup (4 transfers each) and send servo 1 nothing more
    until the group read after all 18: at 2 ms a transfer, servos 1-7 fired again before the first
    goal write, which was refused, and the start faulted (torque off). Now every servo is cleared
    in the loop and all are armed by one broadcast after the first group write."""
    sim_rig.port = FakePortHandler(sim_rig.chain, latency_ms=latency_ms)
    for s in sim_rig.chain.servos.values():
        s.set(Reg.TORQUE_ENABLE, 1)
        s.set(Reg.BUS_WATCHDOG, BUS_WATCHDOG_FIRED)
    units = bus_watchdog_units(rig.safety.bus_watchdog_ms)
    backend = sim_rig.backend(check_budget=False)
    gate = sim_rig.gate(backend)
    with gate:
        assert [s.id for s in sim_rig.chain.servos.values() if s.watchdog_fired] == []
        assert {s.id: s.get(Reg.BUS_WATCHDOG) for s in sim_rig.chain.servos.values()} == \
            {s.id: units for s in sim_rig.chain.servos.values()}
        jaw = rig.servo("jaw").id
        before = sim_rig.chain.servo(jaw).get(Reg.GOAL_POSITION)
        sim_rig.frames(gate, 30, lambda k: {"jaw": 0.2})
        assert gate.fault is None, gate.fault
        assert sim_rig.chain.servo(jaw).get(Reg.GOAL_POSITION) != before
        assert backend.watchdog_recoveries == []   # nothing fired: the product's recovery had no work
        assert not any(s.watchdog_fired for s in sim_rig.chain.servos.values())


def _stopped_within(chain, rig, t_last: float) -> dict[str, float]:
    """Per servo: how long after the host's last packet it stopped (its watchdog fired)."""
    out = {}
    for sv in rig.servos:
        s = chain.servo(sv.id)
        out[sv.name] = math.inf if s.watchdog_fired_at is None else s.watchdog_fired_at - t_last
    return out


def test_a_closed_port_mid_run_leaves_every_servo_stopped_within_the_watchdog_time(sim_rig, rig, caplog) -> None:
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 60, lambda k: {s.name: (s.min + s.max) / 2 + 0.3 * (s.max - s.min) * math.sin(k / 7)
                                            for s in rig.servos})
        sim_rig.port.ser.close()  # a pulled cable: every write from now raises
        t_last = sim_rig.chain.now
        sim_rig.frames(gate, 3, lambda k: {"jaw": 0.1})
        assert gate.mode == "fault" and gate.fault.servo is None and "serial port failed" in gate.fault.message
        sim_rig.sleep(0.5)
    stopped = _stopped_within(sim_rig.chain, rig, t_last)
    limit = rig.safety.bus_watchdog_ms / 1000.0
    assert all(t <= limit + 1e-6 for t in stopped.values()), stopped
    held = {sv.name: sim_rig.chain.servo(sv.id).get(Reg.PRESENT_POSITION) for sv in rig.servos}
    sim_rig.sleep(1.0)
    assert {sv.name: sim_rig.chain.servo(sv.id).get(Reg.PRESENT_POSITION) for sv in rig.servos} == held
    report = gate.backend.torque_report
    assert report.confirmed == () and report.line().startswith("torque off: 0/18 servos confirmed")
    assert "bus watchdog stops them within 100 ms" in report.line()
    # the fault policy and then the safe stop both fail to switch torque off: said once, not twice
    said = [r for r in caplog.records if r.getMessage().startswith("could not disable torque")]
    assert len(said) == 1, [r.getMessage() for r in said]
