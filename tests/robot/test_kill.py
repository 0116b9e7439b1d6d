"""SIGKILL of a running ``nsa replay --backend dynamixel`` (no safe stop can run), and the serial
line cut under it (the safe stop cannot reach the servos): every simulated servo stops by its own
Bus Watchdog within ``safety.bus_watchdog_ms`` of the host's last packet. Each test runs a real
``nsa replay`` process on a pty chain (~10 s, most of it the process start and the bank load)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

from robot.dynamixel.tables import Reg
from robot.simulated.chain import SimChain
from robot.simulated.pty import PtyChain


def _start_replay(replay_files, pty, chain, jaw: int, tmp_path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "nsa.cli", "replay", str(replay_files["clip"]),
                             "--backend", "dynamixel", "--port", pty.path, "--model", str(replay_files["bank"]),
                             "--retarget", str(replay_files["retarget"]), "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not chain.servo(jaw).torque and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert chain.servo(jaw).torque, f"playback never started: {proc.communicate()[1][-2000:]}"
    time.sleep(0.5)
    return proc


def _late(chain, rig, t_end: float, limit_s: float) -> dict[str, tuple]:
    """Servos that did not stop within the watchdog time of the last packet they received, or
    later than that after the host's end (a packet already in the pty may still arrive: one frame)."""
    out = {}
    for sv in rig.servos:
        s = chain.servo(sv.id)
        t = s.watchdog_fired_at
        if t is None or t - s.fed_at > limit_s + 1e-6 or t - t_end > limit_s + 1.0 / rig.frame_rate:
            out[sv.name] = (t, s.fed_at, t_end)
    return out


def test_sigkill_mid_replay_every_servo_stops_within_the_watchdog_time(replay_files, rig, tmp_path) -> None:
    chain = SimChain.from_rig(rig)
    jaw = rig.servo("jaw").id
    limit_s = rig.safety.bus_watchdog_ms / 1000.0
    with PtyChain(chain) as pty:
        proc = _start_replay(replay_files, pty, chain, jaw, tmp_path)
        # Every servo armed, none stopped, when the kill comes. On a loaded host the servos can
        # have fired a moment before (the VM's CPUs taken ~100 ms at a time: the replay's own
        # recovery then clears and re-arms them, 0 in between); the kill waits for all armed.
        armed = rig.safety.bus_watchdog_ms // 20
        t_wait = time.monotonic()
        while not all(chain.servo(sv.id).get(Reg.BUS_WATCHDOG) == armed for sv in rig.servos) and \
                time.monotonic() - t_wait < 2.0:
            time.sleep(0.001)
        assert all(chain.servo(sv.id).get(Reg.BUS_WATCHDOG) == armed for sv in rig.servos), \
            {sv.name: chain.servo(sv.id).get(Reg.BUS_WATCHDOG) for sv in rig.servos}
        with chain.lock:   # a stop before the kill does not count as the one after it
            for sv in rig.servos:
                chain.servo(sv.id).watchdog_fired_at = None
        proc.kill()
        t_kill = pty.clock()
        proc.communicate(timeout=30)
        time.sleep(3 * limit_s)
        held = {sv.name: chain.servo(sv.id).get(Reg.PRESENT_POSITION) for sv in rig.servos}
        time.sleep(0.3)
        after = {sv.name: chain.servo(sv.id).get(Reg.PRESENT_POSITION) for sv in rig.servos}
        assert pty.error is None
    assert proc.returncode == -signal.SIGKILL
    late = _late(chain, rig, t_kill, limit_s)
    assert not late, f"servos that did not stop within {limit_s * 1000:.0f} ms: {late}"
    assert after == held  # stopped: nothing moves any more
    # the watchdog stops the servos; it does not switch torque off (the e-Manual): they hold
    assert all(chain.servo(sv.id).torque for sv in rig.servos)


def test_a_line_cut_mid_replay_every_servo_stops_and_the_cli_says_torque_is_unconfirmed(replay_files, rig,
                                                                                        tmp_path) -> None:
    chain = SimChain.from_rig(rig)
    jaw = rig.servo("jaw").id
    limit_s = rig.safety.bus_watchdog_ms / 1000.0
    pty = PtyChain(chain).start()
    proc = _start_replay(replay_files, pty, chain, jaw, tmp_path)
    t_cut = pty.clock()
    pty.stop()  # the adapter is gone: the host's writes fail, nothing reaches the servos
    _, err = proc.communicate(timeout=60)
    chain.advance_to(t_cut + 3 * limit_s)  # the servos' time goes on without the pty
    late = _late(chain, rig, t_cut, limit_s)
    assert not late, f"servos that did not stop within {limit_s * 1000:.0f} ms: {late}"
    assert proc.returncode == 1 and "Traceback" not in err, err[-2000:]
    last = err.strip().splitlines()[-1]
    assert last.startswith("torque off: 0/18 servos confirmed") and "bus watchdog stops them" in last, err[-2000:]
    assert err.count("could not disable torque") == 1, err[-4000:]  # the fault policy's try, not repeated
