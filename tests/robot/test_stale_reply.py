"""A late reply is never taken for the answer to the next request.

Protocol 2.0 status packets carry the servo's id but not the register they answer, and the SDK
matches replies by id. Under load (test_cli's replay with ``safe_state = "neutral"`` beside two
CPU hogs, 4 runs of 4) a reply to a retried read of MIN_POSITION_LIMIT came after the bus had
stopped waiting for it, and the next read, MAX_POSITION_LIMIT (the same size), took it: the rig
was refused with "position limits in EEPROM are 0..0 ticks". The real SDK on the simulated chain
in virtual time, with one reply made late by as much as a slow host delays it.
"""

from __future__ import annotations

import pytest

from robot.dynamixel.bus import DynamixelBus
from robot.dynamixel.tables import Reg, model_spec

NECK_ROLL = 3
# late by more than a reply timeout: one retry (4-8 ms) or two (9-16 ms), the read then succeeds;
# 6 and 12 ms gave the next read the stale value before the fix
DELAYS_MS = (5, 6, 7, 8, 10, 12, 14, 15)


def _bus(sim_rig) -> DynamixelBus:
    sim_rig.port.baudrate = sim_rig.chain.baudrate
    assert sim_rig.port.openPort()
    return DynamixelBus(sim_rig.port, {s.id: model_spec(s.model) for s in sim_rig.rig.servos}, retries=2)


@pytest.mark.parametrize("delay_ms", DELAYS_MS)
def test_the_read_after_a_retried_read_gets_its_own_register(make_sim_rig, delay_ms) -> None:
    sim_rig = make_sim_rig()
    bus = _bus(sim_rig)
    servo = sim_rig.chain.servo(NECK_ROLL)
    servo.set(Reg.MIN_POSITION_LIMIT, 1000)
    servo.set(Reg.MAX_POSITION_LIMIT, 3000)
    sim_rig.chain.delay_replies(NECK_ROLL, delay_ms / 1000, count=1)
    assert bus.read(NECK_ROLL, Reg.MIN_POSITION_LIMIT) == 1000
    assert bus.stats.retries >= 1, "the reply was not late enough to need a retry"
    assert bus.read(NECK_ROLL, Reg.MAX_POSITION_LIMIT) == 3000
    assert bus.read(NECK_ROLL, Reg.PRESENT_POSITION) == servo.get(Reg.PRESENT_POSITION)
    # a later try's reply still on its way was thrown away (6 and 12 ms: one was), not left for the next request
    assert bus.stats.stale_replies <= bus.stats.retries
    if delay_ms in (6, 12):
        assert bus.stats.stale_replies >= 1
    print(f"late {delay_ms} ms: {bus.stats.retries} retries, {bus.stats.stale_replies} stale replies dropped")


def test_a_read_without_retries_costs_no_resync(sim_rig) -> None:
    bus = _bus(sim_rig)
    before = sim_rig.chain.stats.packets.get("READ", 0)
    assert bus.read(NECK_ROLL, Reg.MAX_POSITION_LIMIT) == sim_rig.chain.servo(NECK_ROLL).get(Reg.MAX_POSITION_LIMIT)
    assert sim_rig.chain.stats.packets.get("READ", 0) - before == 1 and bus.stats.stale_replies == 0
