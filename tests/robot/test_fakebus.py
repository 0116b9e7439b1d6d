"""The bus-level fake itself, and that it and the byte-level chain agree on what the backend
does (same goals written for the same frames)."""

from __future__ import annotations

import math

import pytest

from robot.dynamixel.backend import DynamixelBackend
from robot.dynamixel.backend import SUSPECT_PROBES
from robot.dynamixel.bus import Bus
from robot.dynamixel.tables import Reg
from robot.errors import CommError, ServoFaultError
from robot.safety import SafetyGate
from robot.simulated.chain import SimChain
from robot.simulated.fakebus import FakeBus


def _frames(rig, k):
    return {s.name: (s.min + s.max) / 2 + 0.3 * (s.max - s.min) * math.sin(k / 7 + j) for j, s in enumerate(rig.servos)}


def _fake(rig):
    chain = SimChain.from_rig(rig)
    return chain, FakeBus(chain, names={s.id: s.name for s in rig.servos})


def test_fakebus_is_a_bus_with_the_errors_of_the_real_one(rig) -> None:
    chain, bus = _fake(rig)
    assert isinstance(bus, Bus)
    assert bus.ping(4) == 1020
    bus.write(4, Reg.TORQUE_ENABLE, 1)
    with pytest.raises(ServoFaultError, match=r"jaw \(id 4\): write return_delay_time refused"):
        bus.write(4, Reg.RETURN_DELAY_TIME, 3)  # EEPROM locked while torque is on
    chain.vanish(5)
    with pytest.raises(CommError, match=r"upper_lip \(id 5\): PING: no reply"):
        bus.ping(5)
    assert 5 not in bus.broadcast_ping()
    r = bus.sync_reader(Reg.PRESENT_CURRENT, Reg.PRESENT_POSITION, [4, 5]).read()
    assert r.missing == [5] and 4 in r.raw


def test_both_tiers_write_the_same_goals_for_the_same_frames(sim_rig, rig) -> None:
    chain_b, bus = _fake(rig)
    gates = [sim_rig.gate(), SafetyGate(DynamixelBackend(rig, bus=bus, clock=lambda: chain_b.now), rig,
                                        clock=lambda: chain_b.now)]
    for gate, chain in zip(gates, (sim_rig.chain, chain_b)):
        with gate:
            for k in range(40):
                t = chain.now
                gate.send(_frames(rig, k))
                chain.advance_to(max(chain.now, t + 1 / 60))
            goals = {i: chain.servo(i).get(Reg.GOAL_POSITION) for i in chain.servos}
            if chain is sim_rig.chain:
                byte_level = goals
    assert goals == byte_level


def test_backend_on_the_fakebus_reports_hardware_errors_and_absent_servos(rig) -> None:
    chain, bus = _fake(rig)
    be = DynamixelBackend(rig, bus=bus, clock=lambda: chain.now)
    be.connect()
    chain.hardware_error(17, "overload")
    chain.advance_to(chain.now + 1.0)
    be.write_targets({"jaw": 0.1})
    assert be.read_state()["lid_l"].hardware_error == 0x20
    chain.vanish(9)
    chain.advance_to(chain.now + 1.0)
    for _ in range(1 + SUSPECT_PROBES):  # isolated at once, then one PING a frame
        be.write_targets({"jaw": 0.1})
    with pytest.raises(CommError, match=r"corner_r_pull \(id 9\): no status packet") as e:
        be.read_state()
    assert e.value.cause == "timeout" and e.value.servo == "corner_r_pull"
    assert "corner_r_pull" not in be.read_state() and "corner_r_pull" in be.absent
    be.close()
    assert bus.closed
