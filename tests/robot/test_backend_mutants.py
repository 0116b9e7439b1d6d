"""robot/dynamixel/backend.py under mutation, session 25 (docs/results/safety_mutation.md,
"Session 25: S"): a hole the chosen-but-not-run mutants of session 24 showed, closed. The real SDK
on the simulated chain in virtual time (conftest's ``sim_rig``); "dx N" are ids of that listing."""

from __future__ import annotations

from robot.dynamixel.tables import Reg


def test_torque_on_holds_each_servo_where_it_is_clamped_into_the_rig_range(sim_rig) -> None:
    """Torque goes on with each servo's goal at its present position, clamped into the rig's
    range (a jaw left open past its limit is pulled to the limit, not further). ``max`` for the
    outer ``min`` (dx 918) sent every servo to its upper limit at torque-on."""
    rig, chain = sim_rig.rig, sim_rig.chain
    be = sim_rig.backend()
    with be:
        lo, hi = be.tick_limits["jaw"]
        chain.servo(rig.servo("jaw").id).pos = float(hi + 40)   # moved by hand past the rig's range
        sim_rig.sleep(0.01)
        be.enable_torque()
        for s in rig.servos:
            servo = chain.servo(s.id)
            lo, hi = be.tick_limits[s.name]
            present = servo.get(Reg.PRESENT_POSITION)
            assert servo.torque and servo.get(Reg.GOAL_POSITION) == min(max(present, lo), hi), s.name
        assert chain.servo(rig.servo("jaw").id).get(Reg.GOAL_POSITION) == be.tick_limits["jaw"][1]


def test_a_servo_with_a_hardware_alert_is_switched_off_and_confirmed(sim_rig) -> None:
    """A servo reporting a hardware error that does not shut it down (input voltage) keeps
    torque, and every status packet it sends carries the alert bit: torque off still reaches it
    and confirms it, for some servos (the gate's fault handling) and in the one-by-one pass for a
    servo that missed the broadcast. Raising on the alert there (dx 974, 1002) left it on or
    reported it unconfirmed."""
    rig, chain = sim_rig.rig, sim_rig.chain
    jaw, neck = chain.servo(rig.servo("jaw").id), chain.servo(rig.servo("neck_roll").id)
    with sim_rig.backend() as be:
        be.enable_torque()
        chain.hardware_error(jaw.id, "input_voltage")
        chain.hardware_error(neck.id, "input_voltage")
        assert jaw.torque and neck.torque
        be.disable_torque(["jaw"])
        assert not jaw.torque and neck.torque
        real = be.bus.broadcast_write
        be.bus.broadcast_write = lambda reg, value, spec: None if reg == Reg.TORQUE_ENABLE else real(reg, value, spec)
        be.disable_torque()
        be.bus.broadcast_write = real
        assert not any(chain.servo(s.id).torque for s in rig.servos)
        assert len(be.torque_report.confirmed) == len(rig.servos)
