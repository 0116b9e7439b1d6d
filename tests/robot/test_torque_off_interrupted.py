"""A signal that lands inside the torque-off transfer itself (a stop asked at the very moment a
run ends and the gate leaves its safe state: systemd's SIGTERM as a replay finishes) still ends
with every servo torque-off and the torque line true; the interrupt goes on afterwards (the exit
code stays 128 + the signal). Before: the KeyboardInterrupt left ``disable_torque`` half done
(torque on, or off but unconfirmed) and the line said "torque off: it was never switched on".
The real SDK on the simulated chain; the signal is a KeyboardInterrupt raised from the port's
write, where a handler running between bytecodes inside the SDK's transfer puts it.
Found by the session-25 integrator walkthrough (docs/results/integrator_walkthrough.md)."""

from __future__ import annotations

import pytest


@pytest.mark.parametrize("nth", [0, 1, 7, 18])   # the broadcast torque-off, then the confirming reads
def test_a_signal_inside_the_torque_off_transfer_still_ends_torque_off(sim_rig, rig, nth) -> None:
    gate = sim_rig.gate()
    gate.__enter__()
    sim_rig.frames(gate, 10, lambda k: {"jaw": 0.2, "neck_yaw": -0.1})
    assert all(sim_rig.chain.servo(s.id).torque for s in rig.servos)
    port, writes = sim_rig.port, {"n": 0}
    real = port.writePort

    def write(packet):
        writes["n"] += 1
        if writes["n"] - 1 == nth:
            raise KeyboardInterrupt("signal SIGTERM")
        return real(packet)

    port.writePort = write
    with pytest.raises(KeyboardInterrupt):
        gate.__exit__(None, None, None)   # the run's end: the rig's safe state (torque off)
    assert writes["n"] > nth, "the signal never landed"
    left_on = [s.name for s in rig.servos if sim_rig.chain.servo(s.id).torque]
    assert not left_on, left_on
    assert gate.backend.torque_report is not None
    assert gate.backend.torque_report.line() == "torque off: 18/18 servos confirmed"
