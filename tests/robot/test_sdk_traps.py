"""The dynamixel_sdk 4.1.0 traps, shown on the stock SDK and then handled by our bus: one absent
servo fails a whole GroupSyncRead, an exception mid-transfer leaves the port "busy" forever, and a
missing reply busy-waits ~34 ms."""

from __future__ import annotations

import math

import pytest
from dynamixel_sdk import COMM_PORT_BUSY, COMM_SUCCESS, GroupSyncRead, PacketHandler

from robot.dynamixel.bus import DynamixelBus
from robot.dynamixel.tables import MODELS, Reg
from robot.errors import CommError
from robot.simulated.chain import SimChain
from robot.simulated.fakeport import FakePortHandler
from robot.simulated.servo import SimServo

PH = PacketHandler(2.0)


@pytest.fixture
def three():
    chain = SimChain([SimServo(i, MODELS["XL330-M288"], position_tick=2000 + i) for i in (1, 2, 3)])
    port = FakePortHandler(chain, latency_ms=1.0)
    port.openPort()
    bus = DynamixelBus(port, {i: MODELS["XL330-M288"] for i in (1, 2, 3)}, names={1: "a", 2: "b", 3: "c"})
    return chain, port, bus


def test_one_absent_servo_fails_the_stock_group_read_but_not_ours(three) -> None:
    chain, port, bus = three
    chain.vanish(2)
    stock = GroupSyncRead(port, PH, 132, 4)
    for i in (1, 2, 3):
        stock.addParam(i)
    assert stock.txRxPacket() != COMM_SUCCESS
    assert stock.getData(3, 132, 4) == 0  # servo 3 answered, but the SDK reports position 0
    ours = bus.sync_reader(Reg.PRESENT_POSITION, Reg.PRESENT_POSITION, [1, 2, 3]).read()
    assert ours.missing == [2]
    assert ours.data == {1: 2001, 3: 2003}


def test_the_alert_bit_survives_our_group_read(three) -> None:
    chain, port, bus = three
    chain.hardware_error(3, "input_voltage")
    res = bus.sync_reader(Reg.PRESENT_POSITION, Reg.PRESENT_POSITION, [1, 2, 3]).read()
    assert res.errors == {3: 0x80} and bus.hardware_error(3) == 0x01


def test_an_exception_mid_transfer_leaves_the_stock_port_busy_and_ours_recovers(three) -> None:
    chain, port, bus = three
    port.ser.fail_writes = 1
    with pytest.raises(OSError):
        PH.ping(port, 1)  # the stock call: the exception escapes with is_using still True
    assert port.is_using is True
    assert PH.ping(port, 1)[1] == COMM_PORT_BUSY  # ... and every later call is "busy"
    port.is_using = False
    port.ser.fail_writes = 1
    with pytest.raises(CommError, match=r"servo a \(id 1\)|PING: the port failed"):
        bus.ping(1)
    assert port.is_using is False and bus.ping(1) == 1200


def test_missing_reply_wait_follows_the_latency_timer(three) -> None:
    chain, port, bus = three
    for latency in (16.0, 1.0):
        port.latency_ms = latency
        t0 = chain.now
        PH.ping(port, 9)
        # the 10-byte PING on the wire, then the SDK's wait: 11 bytes + 2 x latency + 2 ms
        expected = 10 * 0.01 + 11 * 0.01 + 2 * latency + 2.0
        assert (chain.now - t0) * 1000 == pytest.approx(expected, abs=0.01)


def test_profile_velocity_is_a_hardware_backstop(sim_rig, rig) -> None:
    be = sim_rig.backend()
    be.connect()
    for s in rig.servos:
        spec = MODELS[s.model]
        assert sim_rig.chain.servo(s.id).get(Reg.PROFILE_VELOCITY) == math.ceil(s.max_speed * 1.25 / spec.velocity_unit)


def test_a_servo_heating_under_load_is_stopped_at_the_rig_limit_before_its_own(sim_rig, rig) -> None:
    jaw = sim_rig.chain.servo(4)
    jaw.temperature_c = rig.safety.max_temperature_c - 1.5
    gate = sim_rig.gate()
    with gate:
        jaw.load = 0.9  # the jaw is jammed open
        for _ in range(60 * 30):
            sim_rig.frames(gate, 1, lambda k: {"jaw": 0.3})
            if gate.mode == "fault":
                break
        assert gate.fault is not None and gate.fault.kind == "overheating" and gate.fault.servo == "jaw"
        assert "degC" in gate.fault.message
        assert rig.safety.max_temperature_c < jaw.temperature_c < jaw.get(Reg.TEMPERATURE_LIMIT)
        assert not any(s.torque for s in sim_rig.chain.servos.values())


def test_an_access_error_says_which_of_its_two_causes_it_is(three) -> None:
    """An EEPROM write with torque on gets an Access error, a goal after the servo's Bus Watchdog
    fired a Data Range error (the e-Manual; the simulated servo answered Access until session 28);
    the hint names the one that happened (it used to say "EEPROM registers are locked" for a
    refused goal too, and a real servo's Data Range error said only "outside the servo's range",
    sending a builder to the wrong register or value)."""
    from robot.errors import ServoFaultError

    chain, port, bus = three
    bus.write(1, Reg.TORQUE_ENABLE, 1)
    with pytest.raises(ServoFaultError, match="EEPROM registers are locked") as eeprom:
        bus.write(1, Reg.MIN_POSITION_LIMIT, 100)
    assert "Bus Watchdog" not in str(eeprom.value)
    bus.write(1, Reg.BUS_WATCHDOG, 5)  # 100 ms
    bus.write(1, Reg.GOAL_POSITION, 2100)
    chain.advance_to(chain.now + 0.5)
    assert chain.servo(1).watchdog_fired
    with pytest.raises(ServoFaultError, match="Bus Watchdog fired") as goal:
        bus.write(1, Reg.GOAL_POSITION, 2048)
    assert "EEPROM" not in str(goal.value) and goal.value.servo == "a"
