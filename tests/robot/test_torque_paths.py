"""Every path that turns torque on arms the servos' Bus Watchdog first, seen from the simulated
servos' side: the chain records every torque-on with the servo's Bus Watchdog register at that
moment. The paths (docs/results/safety_mutation.md, "Session 24: S", the audit table):
``nsa replay --backend dynamixel`` and ``nsa live --backend dynamixel`` (through the gate: connect
arms, then torque on), the gate's ``clear_fault`` and a lost servo rejoining (in-process), and
``nsa servo calibrate`` (which must never switch torque on). A SIGKILL of the whole live session
(frame loop and output process at once) leaves no process to switch torque off: every servo stops
by its own watchdog within ``safety.bus_watchdog_ms`` of its last packet."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

from robot.config import load_rig
from robot.dynamixel.tables import BUS_WATCHDOG_MAX
from robot.simulated.chain import SimChain
from robot.simulated.pty import PtyChain
from tests.robot.chain_process import ChainProcess, TorqueChain, torque_chain
from tests.robot.conftest import SimRig
from tests.robot.test_kill import _late, _start_replay
from tests.robot.test_output_process import PARENT, wait_for

RIG = load_rig()


def _unarmed(chain: TorqueChain) -> list[tuple[int, int, float]]:
    return [t for t in chain.torque_ons if not 1 <= t[1] <= BUS_WATCHDOG_MAX]


def _all_on(chain: SimChain) -> bool:
    return all(chain.servo(s.id).torque for s in RIG.servos)


def test_replay_on_the_bus_arms_every_watchdog_before_torque_on(replay_files, tmp_path) -> None:
    chain = TorqueChain.from_rig(RIG)
    jaw = RIG.servo("jaw").id
    limit_s = RIG.safety.bus_watchdog_ms / 1000.0
    with PtyChain(chain) as pty:
        proc = _start_replay(replay_files, pty, chain, jaw, tmp_path)
        proc.kill()   # mid-motion
        t_kill = pty.clock()
        proc.communicate(timeout=30)
        time.sleep(3 * limit_s)
    assert {t[0] for t in chain.torque_ons} == {s.id for s in RIG.servos}
    assert not _unarmed(chain), f"torque on with the Bus Watchdog off: {_unarmed(chain)}"
    assert not _late(chain, RIG, t_kill, limit_s)


def test_sigkill_of_the_whole_live_session_stops_every_servo_by_its_watchdog() -> None:
    """Frame loop and output process killed together (``kill -9`` of the process group, the OOM
    killer): nobody is left to switch torque off, and the servos stop where they are."""
    chain = TorqueChain.from_rig(RIG)
    limit_s = RIG.safety.bus_watchdog_ms / 1000.0
    with PtyChain(chain, realtime=True) as pty:
        parent = subprocess.Popen([sys.executable, "-c", PARENT, pty.path], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
        try:
            child = int(parent.stdout.readline().split()[0])
            assert wait_for(lambda: _all_on(chain), 30), parent.stderr.read()
            time.sleep(0.3)   # playing a sine on every servo
            os.kill(child, signal.SIGKILL)
            parent.kill()
            t_kill = pty.clock()
            parent.communicate(timeout=30)
            time.sleep(3 * limit_s)
        finally:
            parent.kill()
            parent.wait(10)
    assert not _unarmed(chain), f"torque on with the Bus Watchdog off: {_unarmed(chain)}"
    late = _late(chain, RIG, t_kill, limit_s)
    assert not late, f"servos that did not stop within {limit_s * 1000:.0f} ms: {late}"


def test_clear_fault_and_a_rejoining_servo_take_torque_only_with_the_watchdog_armed(rig) -> None:
    from robot.simulated.fakeport import FakePortHandler

    sr = SimRig(rig)
    sr.chain = chain = TorqueChain.from_rig(rig)
    sr.port = FakePortHandler(chain, latency_ms=1.0)
    cheek = rig.servo("cheek_l").id
    with sr.gate() as gate:
        sr.frames(gate, 5, lambda k: {"jaw": 0.1})
        gate._fault("input_voltage", "jaw", "injected: a hold fault")   # hold: torque kept, nothing written
        sr.frames(gate, 30)
        gate.clear_fault()
        assert gate.fault is None and _all_on(chain)
        chain.vanish(cheek)                 # a servo of safety.continue_without is lost ...
        sr.frames(gate, 20, lambda k: {"jaw": 0.1})
        assert "cheek_l" in gate.degraded
        chain.servo(cheek).reboot()         # ... power-cycled (torque off, watchdog 0) and back
        chain.faults.vanished.discard(cheek)
        sr.frames(gate, int(2.5 * rig.frame_rate), lambda k: {"jaw": 0.1})
        assert "cheek_l" not in gate.degraded and chain.servo(cheek).torque
    ons = [t for t in chain.torque_ons if t[0] == cheek]
    assert len(ons) == 2, chain.torque_ons
    assert not _unarmed(chain), f"torque on with the Bus Watchdog off: {_unarmed(chain)}"


def test_servo_calibrate_never_switches_torque_on(tmp_path) -> None:
    # the chain in its own process (tests/robot/chain_process.py): served from a thread of this
    # one, a PING reply came late once ("PING failed", session 25's traced run)
    rig_file = tmp_path / "rig.toml"
    shutil.copy(RIG.path, rig_file)
    with ChainProcess(torque_chain) as (chain, pty):
        for extra in ([], ["--write-eeprom"]):
            r = subprocess.run([sys.executable, "-m", "nsa.cli", "servo", "calibrate", "--port", pty.path,
                                "--rig", str(rig_file), "--non-interactive", *extra, "--json"],
                               capture_output=True, text=True, timeout=120)
            assert r.returncode == 0, r.stderr[-2000:]
        assert len(chain.servos) == len(RIG.servos) and chain.get("torque_ons") == []
    assert pty.error is None
