"""A start that cannot switch every servo's torque on fails, with every servo's torque off
(session 30, S). The real SDK on the simulated chain in virtual time (conftest's ``sim_rig``).

Before: ``enable_torque`` was the one start-up step that did not wait for late replies, and a
servo whose torque-on write got no status packet was a gate fault like any other: for a servo in
``safety.continue_without`` the show went on "degraded", the servos after it in the rig never
switched on (they stood limp through the show), those before it on; for any other servo the gate
latched a comm fault, eased towards neutral and reported it as a fault of the run. And a connect
that failed in its set-up left alone any servo a killed run had left with torque on (its Bus
Watchdog cleared by the set-up: nothing would ever stop it)."""

from __future__ import annotations

import pytest

from robot.dynamixel.backend import CONNECT_REPLY_WAIT_S
from robot.dynamixel.tables import Reg
from robot.errors import CommError

# A lost status packet is the simulated chain's own, tested fault knob (``SimChain.lose_write_status``,
# tests/robot/test_chain.py): the servo carries out the write and its reply never comes.


def _torque(chain) -> dict[int, int]:
    return {i: s.get(Reg.TORQUE_ENABLE) for i, s in chain.servos.items()}


@pytest.mark.parametrize("name", ["jaw", "corner_l_pull", "lid_r"])
def test_a_servo_that_does_not_answer_its_torque_on_fails_the_start_with_every_torque_off(sim_rig, name) -> None:
    """jaw (fault policy comm: neutral), corner_l_pull (continue_without: the show went on without
    it, servos 8-18 never switched on) and lid_r (the last: 17 servos already on)."""
    rig, chain = sim_rig.rig, sim_rig.chain
    sid = rig.servo(name).id
    chain.lose_write_status(sid, Reg.TORQUE_ENABLE, 1)
    gate = sim_rig.gate()
    t0 = chain.now
    with pytest.raises(CommError) as e:
        with gate:
            pytest.fail("the start went on with a servo that did not answer its torque-on")
    msg = str(e.value)
    assert "\n" not in msg
    assert f"servo {name} (id {sid}): write torque_enable=1 failed: no status packet after 3 tries" in msg
    assert msg.endswith(f"the start failed: torque off on every servo ({len(rig.servos)} confirmed)")
    assert e.value.servo == name
    assert chain.faults.lost_status[sid] == 3             # its three tries, each waited for
    assert chain.now - t0 >= 3 * CONNECT_REPLY_WAIT_S
    assert all(on == 0 for on in _torque(chain).values()), _torque(chain)
    assert gate.mode == "closed" and gate.fault is None   # a failed start, not a fault of a run


def test_torque_on_replies_that_come_late_are_waited_for(sim_rig) -> None:
    """A loaded host's tty layer hands replies over late (up to 137 ms beside two CPU hogs): jaw's
    three replies after connect (its position read of enable_torque, three tries) come 150 ms
    late. enable_torque kept the frame's own timeouts (a few ms on this port) and the start was
    refused with every servo there; now it waits as connect does, and the run after it keeps the
    frame's timeouts."""
    chain, sid = sim_rig.chain, sim_rig.rig.servo("jaw").id
    backend = sim_rig.backend()
    backend.connect()
    try:
        chain.delay_replies(sid, 0.150, count=3)
        backend.enable_torque()
        assert all(on == 1 for on in _torque(chain).values())
        assert chain.faults.late[sid] == 0                         # the late replies did come
        assert backend.bus.port.min_timeout_ms == 0.0 < CONNECT_REPLY_WAIT_S
        # one servo rejoining mid-show is not waited for: the frame's clock
        backend.disable_torque(["jaw"])
        chain.delay_replies(sid, 0.150, count=3)
        with pytest.raises(CommError, match=r"servo jaw \(id 4\): read present_position failed"):
            backend.enable_torque(["jaw"])
    finally:
        backend.close()


def test_a_connect_that_fails_in_its_set_up_leaves_no_servo_with_torque_on(sim_rig) -> None:
    """A killed run left every servo with torque on. The next start's set-up clears each servo's
    Bus Watchdog (so goals are taken again) and then fails on neck_yaw's watchdog write (no status
    packet after 3 tries, session 29's one failure of 84 beside two hogs): before, the servos stayed
    on with their watchdogs cleared, nobody in control; now every one is switched off, and the
    error says so."""
    chain = sim_rig.chain
    for s in chain.servos.values():
        s.set(Reg.TORQUE_ENABLE, 1)
    sid = sim_rig.rig.servo("neck_yaw").id
    chain.lose_write_status(sid, Reg.BUS_WATCHDOG, 0)
    backend = sim_rig.backend()
    with pytest.raises(CommError) as e:
        backend.connect()
    assert all(on == 0 for on in _torque(chain).values()), _torque(chain)
    msg = str(e.value)
    assert "\n" not in msg
    assert "servo neck_yaw (id 2): write bus_watchdog=0 failed: no status packet after 3 tries" in msg
    assert msg.endswith("the start failed: torque off sent to every servo")
    assert chain.faults.lost_status[sid] == 3 and not backend.connected and backend.bus is None


def test_the_lost_status_leaves_the_backends_other_transfers_alone(sim_rig) -> None:
    """(The harness, through the backend's bus) only the named write loses its status packet: a
    read of the same register and a write of another value answer."""
    chain = sim_rig.chain
    chain.lose_write_status(4, Reg.TORQUE_ENABLE, 1)
    backend = sim_rig.backend()
    backend.connect()
    try:
        bus = backend.bus
        bus.write(4, Reg.TORQUE_ENABLE, 0)
        assert bus.read(4, Reg.TORQUE_ENABLE) == 0 and chain.faults.lost_status[4] == 0
    finally:
        backend.close()


def test_nsa_replay_on_a_head_whose_jaw_does_not_answer_its_torque_on(replay_files, tmp_path) -> None:
    """What the user sees: `nsa replay --backend dynamixel` on a chain in its own process whose jaw
    switches on but sends no status packet for it. Before: the run started with a comm fault
    latched (neutral) and reported it as a fault of the show. Now: exit 1, one line naming the
    servo and saying every servo's torque is off (after the command's torque line, "torque off: 18/18
    servos confirmed"); no servo holds torque afterwards; nothing played. On 2dabbb1: exit 0, the
    show played with the fault latched ("comm fault: ... -> neutral")."""
    import subprocess
    import sys

    from tests.robot.chain_process import ChainProcess, silent_torque_on_chain

    with ChainProcess(silent_torque_on_chain) as (chain, pty):
        r = subprocess.run([sys.executable, "-m", "nsa.cli", "replay", str(replay_files["clip"]), "--backend",
                            "dynamixel", "--port", pty.path, "--model", str(replay_files["bank"]), "--retarget",
                            str(replay_files["retarget"]), "--out", str(tmp_path / "o")],
                           capture_output=True, text=True, timeout=180)
        on = [i for i, s in chain.servos.items() if s.get(Reg.TORQUE_ENABLE)]
    assert pty.error is None
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert on == [], on
    errors = [line for line in r.stderr.splitlines() if line.startswith("nsa: error:")]
    assert len(errors) == 1, r.stderr[-2000:]
    assert errors[0].startswith("nsa: error: servo jaw (id 4): write torque_enable=1 failed: no status packet "
                                "after 3 tries"), errors[0]
    assert errors[0].endswith("the start failed: torque off on every servo (18 confirmed)"), errors[0]
    assert not (tmp_path / "o" / "servos_sent.csv").exists()   # nothing was played
