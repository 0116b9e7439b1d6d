"""SIGKILL of a running ``nsa replay --backend dynamixel`` (no safe stop can run): every simulated
servo stops by its own Bus Watchdog within ``safety.bus_watchdog_ms`` of the host's last packet."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from robot.dynamixel.tables import Reg
from robot.simulated.chain import SimChain
from robot.simulated.pty import PtyChain


def test_sigkill_mid_replay_every_servo_stops_within_the_watchdog_time(replay_files, rig, tmp_path) -> None:
    chain = SimChain.from_rig(rig)
    jaw = rig.servo("jaw").id
    limit_s = rig.safety.bus_watchdog_ms / 1000.0
    with PtyChain(chain) as pty:
        proc = subprocess.Popen([sys.executable, "-m", "nsa.cli", "replay", str(replay_files["clip"]),
                                 "--backend", "dynamixel", "--port", pty.path, "--model", str(replay_files["bank"]),
                                 "--retarget", str(replay_files["retarget"]), "--out", str(tmp_path / "out")],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 120
        while not chain.servo(jaw).torque and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert chain.servo(jaw).torque, f"playback never started: {proc.communicate()[1][-2000:]}"
        time.sleep(0.5)
        assert all(chain.servo(sv.id).get(Reg.BUS_WATCHDOG) == rig.safety.bus_watchdog_ms // 20 for sv in rig.servos)
        proc.kill()
        t_kill = pty.clock()
        proc.communicate(timeout=30)
        time.sleep(3 * limit_s)
        fired = {sv.name: chain.servo(sv.id).watchdog_fired_at for sv in rig.servos}
        held = {sv.name: chain.servo(sv.id).get(Reg.PRESENT_POSITION) for sv in rig.servos}
        time.sleep(0.3)
        after = {sv.name: chain.servo(sv.id).get(Reg.PRESENT_POSITION) for sv in rig.servos}
        assert pty.error is None
    assert proc.returncode == -signal.SIGKILL
    late = {n: t for n, t in fired.items() if t is None or t - t_kill > limit_s}
    assert not late, f"servos that did not stop within {limit_s * 1000:.0f} ms of the kill: {late}"
    assert after == held  # stopped: nothing moves any more
    # the watchdog stops the servos; it does not switch torque off (the e-Manual): they hold
    assert all(chain.servo(sv.id).torque for sv in rig.servos)
