"""The output process (nsa.live.output_process) on the simulated Protocol 2.0 chain served on a
pty: the SafetyGate's limits and velocity caps hold at the bus whatever the parent puts in the
ring; a parent killed with SIGKILL or gone silent leaves the servos torque-off; a child killed
(or hung) stops the parent with a clear error within a bounded time, and its servos stop by
their own Bus Watchdog. Each test starts one output process (~1-2 s: a fresh interpreter that
connects 18 servos)."""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nsa.cli import _live_gate
from nsa.live.config import LiveConfig
from nsa.live.output import OutputStopped
from nsa.live.output_process import ProcessGate
from robot.dynamixel.tables import Reg, model_spec
from robot.dynamixel.units import ServoUnits
from robot.simulated.chain import SimChain
from robot.simulated.pty import PtyChain

FPS = 60.0
TICK_RAD = 2 * np.pi / 4096   # one position tick of the X series


class GoalChain(SimChain):
    """The chain, keeping every servo's goal (rad) after each goal SYNC_WRITE it received, with
    the time it arrived."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.goals: list[tuple[float, np.ndarray]] = []
        self.units: list[tuple[int, ServoUnits]] = []
        self.goal_lock = threading.Lock()

    def _handle(self, pkt):
        # every goal SYNC_WRITE on its own, also when the tty layer delivers two in one read
        out = super()._handle(pkt)
        if pkt.name == "SYNC_WRITE" and self.units:
            q = np.array([u.to_rad(self.servo(i).get(Reg.GOAL_POSITION)) for i, u in self.units])
            with self.goal_lock:
                self.goals.append((self.now, q))
        return out

    def since(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        with self.goal_lock:
            rows = [(tt, q) for tt, q in self.goals if tt >= t]
        return np.array([t for t, _ in rows]), np.array([q for _, q in rows]).reshape(len(rows), len(self.units))


def goal_chain(rig, kind: type[GoalChain] = GoalChain) -> GoalChain:
    chain = kind.from_rig(rig)
    chain.units = [(s.id, ServoUnits.for_servo(s, model_spec(s.model))) for s in rig.servos]
    return chain


def process_gate(rig, port: str, **kw) -> ProcessGate:
    """The gate ``nsa live --backend dynamixel`` runs on (settings overridden by ``kw``)."""
    gate, clock = _live_gate("dynamixel", rig, port, LiveConfig.load(output_hz=100.0), FPS, paced=True)
    assert isinstance(gate, ProcessGate) and clock is None
    gate.output.settings = dataclasses.replace(gate.output.settings, **kw)
    return gate


def wait_for(cond, timeout: float, step: float = 0.005) -> float | None:
    """Seconds until ``cond()`` held, None if it did not within ``timeout``."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return time.monotonic() - t0
        time.sleep(step)
    return None


def put_frames(out, pose, n: int, fps: float = FPS) -> None:
    """Hand the output process ``n`` frames of ``pose`` at the frame rate, checking it each time
    as the frame loop does."""
    for k in range(n):
        out.check()
        out.put(k, pose)
        time.sleep(1 / fps)


def torque_all_off(chain: SimChain, rig) -> bool:
    return not any(chain.servo(s.id).torque for s in rig.servos)


# -- limits and caps at the bus, for any frame stream ----------------------------------------
@pytest.fixture(scope="module")
def live_output(rig):
    chain = goal_chain(rig)
    with PtyChain(chain, realtime=True) as pty:
        gate = process_gate(rig, pty.path)
        with gate:
            gate.output.start()
            yield chain, gate
        assert torque_all_off(chain, rig)   # a normal stop: the rig's safe state, torque off
        assert gate.stats.as_dict()["frames"] > 0


_value = st.one_of(st.floats(-4.0, 4.0), st.floats(-1e6, 1e6), st.sampled_from([np.nan, np.inf, -np.inf]))


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frames=st.lists(st.lists(_value, min_size=18, max_size=18), min_size=4, max_size=20),
       jump=st.integers(0, 3))
def test_goals_at_the_bus_stay_inside_the_limits_and_velocity_caps_for_any_frames(live_output, rig, frames,
                                                                                    jump):
    chain, gate = live_output
    out = gate.output
    lo = np.array([s.min for s in rig.servos])
    hi = np.array([s.max for s in rig.servos])
    vmax = np.array([s.max_speed for s in rig.servos])
    t0 = chain.now
    steal0 = _cpu_steal_s()
    k0 = getattr(out, "_test_k", 0) + jump   # frame numbers may skip, as a late loop's would
    for i, q in enumerate(frames):
        out.check()
        out.put(k0 + i, np.array(q, dtype=float))
        time.sleep(1 / FPS)
    out._test_k = k0 + len(frames)
    time.sleep(0.05)
    t, q = chain.since(t0)
    steal = max((b - a for a, b in zip(steal0, _cpu_steal_s())), default=0.0)   # the worst vCPU's
    # It kept sending at its own rate, on the host's clock: a hypervisor that takes this VM's
    # CPUs stops every process, the output process too (its trace, session 29: wake-ups ~100 ms
    # late with no run delay, 1.99 s of CPU stolen in a 20 s run; "assert 4 >= 5" twice in the
    # area suite). A frame is excused per frame's worth of CPU time stolen from the vCPU that lost
    # the most (/proc/stat: the output process runs on one at a time).
    assert len(t) >= len(frames) - math.ceil(steal * FPS), (len(t), len(frames), f"steal {steal:.3f} s")
    assert gate.fault is None
    eps = 1.5 * TICK_RAD
    assert np.all(q >= lo - eps) and np.all(q <= hi + eps), "a goal outside the joint limits reached the bus"
    # the gate bounds each step by max_speed x min(real dt, one rig frame): per write, and over
    # any stretch of writes (bus time stamps jitter by the host's scheduling, hence 2 frames' slack)
    step = np.abs(np.diff(q, axis=0))
    assert np.all(step <= vmax / rig.frame_rate + eps), "a step beyond the velocity cap reached the bus"
    for i in range(0, len(t), 5):
        span = np.abs(q[i:] - q[i]) - vmax * (t[i:, None] - t[i] + 2 / rig.frame_rate)
        assert np.all(span <= eps), "motion faster than the velocity cap reached the bus"


# -- the parent lost ---------------------------------------------------------------------------
# The parent as `nsa live --backend dynamixel` runs it: nsa.cli's handlers turn SIGINT, SIGTERM
# and SIGHUP into a safe stop (the gate's exit), then the torque line on stderr. Prints the output
# process's pid and the ring's name once it plays, and the output's stats as JSON after the stop.
PARENT = textwrap.dedent("""
    import json, signal, sys, time
    import numpy as np
    from nsa.cli import _SIGNALS, _interrupt, _live_gate
    from nsa.live.config import LiveConfig
    from robot.config import load_rig

    if __name__ == "__main__":
        for s in _SIGNALS:
            signal.signal(s, _interrupt)
        rig = load_rig()
        gate, _ = _live_gate("dynamixel", rig, sys.argv[1], LiveConfig.load(output_hz=100.0), 60.0, paced=True)
        try:
            with gate:
                gate.output.start()
                print(gate.output.proc.pid, gate.output.ring.name, flush=True)
                neutral = np.array([s.neutral for s in rig.servos])
                k = 0
                while True:
                    gate.output.check()
                    gate.output.put(k, neutral + 0.1 * np.sin(k / 10.0))
                    k += 1
                    time.sleep(1 / 60)
        except KeyboardInterrupt as e:
            print(json.dumps(gate.output.stats(), default=str), flush=True)
            print(f"stopped: {e}; {gate.backend.torque_report.line()}", file=sys.stderr, flush=True)
            sys.exit(1)
""")



def test_sigkill_of_the_parent_leaves_the_servos_torque_off_and_the_child_exits(rig):
    chain = goal_chain(rig)
    jaw = rig.servo("jaw").id
    with PtyChain(chain, realtime=True) as pty:
        parent = subprocess.Popen([sys.executable, "-c", PARENT, pty.path], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True)
        try:
            pid, ring = parent.stdout.readline().split()
            child = int(pid)
            assert wait_for(lambda: chain.servo(jaw).torque, 30), parent.stderr.read()
            assert wait_for(lambda: len(chain.goals) > 30, 10)      # it is playing
            parent.kill()
            parent.wait(10)
            took = wait_for(lambda: torque_all_off(chain, rig), 5.0)
            assert took is not None, "the servos kept torque after the parent was killed"
            assert took < 1.0
            assert wait_for(lambda: not _alive(child), 5.0) is not None, "the output process outlived its parent"
            # the ring the killed parent made is removed (by the child), with no "resource_tracker:
            # There appear to be 1 leaked shared_memory objects" warning once the session is over
            _, err = parent.communicate(timeout=30)   # EOF: the child and the resource tracker are gone too
            assert "leaked shared_memory" not in err, err[-2000:]
            assert not (Path("/dev/shm") / ring.lstrip("/")).exists()
        finally:
            parent.kill()
            parent.wait(10)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:   # a zombie (not reaped yet, its parent gone) is not alive
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _cpu_steal_s() -> list[float]:
    """CPU time the hypervisor has stolen from each vCPU (s, /proc/stat's cpuN lines; [] where
    there is none)."""
    try:
        with open("/proc/stat") as f:
            rows = [line.split() for line in f if line.startswith("cpu") and line[3].isdigit()]
        return [int(r[8]) / os.sysconf("SC_CLK_TCK") for r in rows]
    except (OSError, IndexError, ValueError):
        return []


def _exited(pid: int) -> bool:
    """Whether this process's child ``pid`` has exited, every thread of it: waitable (looked at
    without reaping it, WNOWAIT) or reaped already. Not /proc's state: the leader thread shows "Z"
    while the others still exit, and the last one tears down the locked memory (mlockall): the
    [kill] half once saw "dead after 0.0001 s" and the check raise 0.064 s later, unloaded."""
    try:
        return os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None
    except ChildProcessError:
        return True


def _state(pid: int) -> str | None:
    """The process's state letter (T stopped, Z zombie, ...), None when it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return None


class Teardown(threading.Thread):
    """Watches a SIGSTOPped child of this process: when it leaves the stop (the SIGKILL reached
    it) and when it has exited (``_exited``). Between the two is the kernel's teardown of the
    process, the host's time, not the product's: on a loaded host, 0.017-0.125 s for the output
    process (its memory locked: mlockall), session 28."""

    def __init__(self, pid: int):
        super().__init__(daemon=True)
        self.pid = pid
        self.woke: float | None = None
        self.dead: float | None = None
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            st, gone, now = _state(self.pid), _exited(self.pid), time.monotonic()
            if self.woke is None and st != "T":
                self.woke = now
            if gone:
                self.dead = now
                return
            time.sleep(0.0005)

    @property
    def seconds(self) -> float:
        return 0.0 if self.woke is None or self.dead is None else self.dead - self.woke


class TorqueOffChain(GoalChain):
    """The chain, keeping when (CLOCK_MONOTONIC, as the bus would see it) the packet arrived that
    left every servo torque-off after torque had been on."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.torque_off_at: float | None = None
        self.torque_off = threading.Event()
        self._was_on = False

    def _handle(self, pkt):
        out = super()._handle(pkt)
        on = any(s.torque for s in self.servos.values())
        self._was_on = self._was_on or on
        if self._was_on and not on and self.torque_off_at is None:
            self.torque_off_at = time.monotonic()
            self.torque_off.set()
        return out


# The child's timeout runs from the parent's last heartbeat; once it has expired the child sees it
# on its next tick (1 / output_hz = 10 ms) and writes torque off to the 18 servos. The margin is
# what the SCHED_FIFO output process may take beyond the timeout on a loaded host: the slowest
# seen was 0.12 s (0.42 s after the last beat, 60 runs beside two CPU hogs, session 32); the
# bound stays where the test had it (1.0 s after a clock started one frame after the last beat).
SILENT_MARGIN_S = 0.68


def test_a_silent_parent_gets_the_servos_torque_off_after_the_heartbeat_timeout(rig):
    timeout_s = 0.3
    chain = goal_chain(rig, TorqueOffChain)
    assert isinstance(chain, TorqueOffChain)
    with PtyChain(chain, realtime=True) as pty:
        gate = process_gate(rig, pty.path, heartbeat_timeout_s=timeout_s)
        with gate:
            gate.output.start()
            neutral = np.array([s.neutral for s in rig.servos])
            for k in range(20):
                gate.output.put(k, neutral)
                time.sleep(1 / FPS)
            # the last put's beat: the moment the child's timeout runs from (a clock started
            # after the sleep above started late by however long this thread waited for a CPU)
            last_beat = float(gate.output.ring.clk[0])
            assert chain.torque_off.wait(3.0)   # nothing put, nothing checked
            seen = time.monotonic()
            off_after = chain.torque_off_at - last_beat
            print(f"silent parent: torque off at the bus {off_after:.4f} s after the last beat "
                  f"(seen here {seen - chain.torque_off_at:.4f} s later)")
            assert timeout_s <= off_after < timeout_s + SILENT_MARGIN_S
            assert wait_for(lambda: not gate.output.proc.is_alive(), 3.0) is not None
            gate.output.poll_messages()
        assert gate.output.report["reason"].startswith("no heartbeat from the parent")


# -- the child lost -----------------------------------------------------------------------------
@pytest.mark.parametrize("how", ["kill", "hang"])
def test_a_lost_output_process_stops_the_parent_within_bounded_time(rig, how):
    chain = goal_chain(rig)
    limit_s = rig.safety.bus_watchdog_ms / 1000.0
    with PtyChain(chain, realtime=True) as pty:
        gate = process_gate(rig, pty.path, heartbeat_timeout_s=0.3)
        with gate:
            out = gate.output
            out.start()
            put_frames(out, np.array([s.neutral for s in rig.servos]), 20)
            pid = out.proc.pid
            os.kill(pid, signal.SIGKILL if how == "kill" else signal.SIGSTOP)
            t_lost = time.monotonic()
            teardown = None
            if how == "hang":
                wait_for(lambda: _state(pid) == "T", 1.0, 0.0005)
                teardown = Teardown(pid)   # (this thread's SCHED_FIFO, inherited)
                teardown.start()
            t_dead = None            # when the killed child was first seen dead (exited, every thread)
            calm: list[float] = []   # when each check() that found nothing wrong started
            with pytest.raises(OutputStopped) as err:
                while time.monotonic() - t_lost < 5.0:
                    t_check = time.monotonic()
                    if t_dead is None and how == "kill" and _exited(pid):
                        t_dead = t_check
                    out.check()
                    calm.append(t_check)
                    time.sleep(0.003)
                # (seen once beside two CPU hogs, session 28: say what the child had reported)
                pytest.fail(f"check() did not raise in 5 s: alive {out.proc.is_alive()}, report {out.report}, "
                            f"lost {out.lost!r}")
            t_raised = time.monotonic()
            noticed = t_raised - t_lost
            assert "bus watchdog stops them" in str(err.value) and "torque is not confirmed" in str(err.value)
            if how == "kill":
                # The product's claim: the first check() after the child died says so. Timed from
                # its death, not from the SIGKILL: how long the kernel takes to tear the child down
                # is the host's (0.056 and 0.109 s beside two CPU hogs failed "noticed < 0.05",
                # session 28; this thread, at the frame loop's SCHED_FIFO, waited 0.000 s for a CPU
                # in 14 loaded runs, read from /proc/thread-self/schedstat).
                dead_by = t_check if t_dead is None else t_dead   # (None: it died during that check)
                print(f"kill: noticed {noticed:.4f} s, dead after {dead_by - t_lost:.4f} s")
                assert t_raised - dead_by < 0.05, (t_raised - dead_by, noticed)
                assert noticed < 1.0, noticed
            else:
                # The product's claim, on the product's clock: the first check() after the
                # heartbeat timeout (0.3 s) raises, and that check (kill, reap, message) is quick.
                # Not the test loop's cadence: on a loaded 2-core CI host its 3 ms sleep alone
                # overshoots by tens of ms (the old "noticed < 0.4 s" failed there, no product fault).
                assert max(calm, default=t_lost) <= t_lost + 0.3 + 0.005, (max(calm) - t_lost, len(calm))
                # the check that raised, less the kernel's teardown of the child it killed and
                # waited for (0.103 s in all failed < 0.1 once beside two CPU hogs, session 28)
                assert teardown is not None
                teardown.join(1.0)
                took = t_raised - t_check
                print(f"hang: the check that raised took {took:.4f} s, of it the child's teardown "
                      f"{teardown.seconds:.4f} s (woke {teardown.woke}, dead {teardown.dead})")
                assert teardown.dead is not None and teardown.woke is not None and teardown.woke >= t_check
                assert took - teardown.seconds < 0.1, (took, teardown.seconds, noticed)
                assert noticed < 1.0, noticed   # and the whole, as for [kill]
                # how long it was silent, as measured (session 26: op 125-127)
                silent = float(str(err.value).split("stopped ticking for ")[1].split(" s")[0])
                assert 0.3 <= silent <= noticed + 0.1, str(err.value)
            assert not _alive(pid)                 # a hung child is killed: nobody half-owns the bus
        # the parent never wrote to the bus after it: every servo stopped by its own watchdog
        time.sleep(3 * limit_s)
        for s in rig.servos:
            sv = chain.servo(s.id)
            assert sv.watchdog_fired_at is not None and sv.watchdog_fired_at - sv.fed_at <= limit_s + 1e-6, s.name
        line = gate.backend.torque_report.line()
        assert line.startswith("torque off: 0/18 servos confirmed") and "bus watchdog" in line


def test_live_stats_say_when_the_servos_stopped_themselves(rig):
    """Every servo's Bus Watchdog fires while nsa live's output process keeps sending (a loaded
    pty does this); its check finds them and the head plays on. The live stats' ``gate`` (the
    child gate's counts, sent to the parent at the end) say how many times, when, which servos
    and the cause; until session 29 a log line in the child said it, nothing in the JSON."""
    chain = goal_chain(rig)
    with PtyChain(chain, realtime=True) as pty:
        gate = process_gate(rig, pty.path)
        with gate:
            out = gate.output
            out.start()
            pose = np.array([s.neutral for s in rig.servos])
            put_frames(out, pose, 30)
            chain.fire_watchdogs()
            t_fired = chain.now
            put_frames(out, pose + 0.05, 40)
        g = gate.stats.as_dict()   # what LivePipeline.stats() puts under "gate"
    print(g["bus_watchdog_recoveries"], g["bus_watchdog_stops"])
    assert g["faults"] == [] and g["bus_watchdog_recoveries"] >= 1
    assert len(g["bus_watchdog_stops"]) == g["bus_watchdog_recoveries"]
    found = [r for r in g["bus_watchdog_stops"] if len(r["servos"]) == 18]
    assert found, g["bus_watchdog_stops"]
    # a goal went to every servo after the recovery: none stood still to the end
    t, q = chain.since(t_fired)
    assert len(t) and np.allclose(q[-1], pose + 0.05, atol=0.01)
    assert all(r["cause"] in ("check", "host_silent") and r["at_s"] > 0 for r in g["bus_watchdog_stops"])


def test_a_child_that_cannot_connect_is_one_clear_error(rig):
    gate = process_gate(rig, "/dev/nonexistent-nsa-port")
    with pytest.raises(Exception) as err:
        gate.__enter__()
    assert "nonexistent-nsa-port" in str(err.value)
    assert gate.output.proc is None and gate.output.ring is None


def _failing_gate():
    """A gate whose backend fails with an unexpected error after 20 writes (built in the child)."""
    from robot.config import load_rig
    from robot.safety import SafetyGate
    from robot.simulated import MockBackend

    class Failing(MockBackend):
        writes = 0

        def write_targets(self, targets):
            Failing.writes += 1
            if Failing.writes > 20:
                raise RuntimeError("the mock's cable came loose")
            super().write_targets(targets)

    rig = load_rig()
    return SafetyGate(Failing(rig), rig), None


def _torque_on_refused_gate():
    """A gate whose start switches 3 servos on, then a 4th does not answer its torque-on (built
    in the child)."""
    from robot.config import load_rig
    from robot.errors import CommError
    from robot.safety import SafetyGate
    from robot.simulated import MockBackend

    class Refusing(MockBackend):
        def enable_torque(self, names=None):
            super().enable_torque(list(self.servo_names[:3]))
            raise CommError("servo jaw (id 4): write torque_enable=1 failed: no status packet after 3 tries",
                            servo="jaw", servo_id=4)

    rig = load_rig()
    return SafetyGate(Refusing(rig), rig), None


def test_a_start_that_fails_in_the_output_process_says_what_is_true_of_the_torque(rig):
    """nsa live's last line after a start that switched servos on and then failed (session 30):
    the parent reaped the child on its error without its last report, and the line said "torque
    off: it was never switched on" while three servos had been on. It now waits for that report:
    the torque-off the child's safe stop confirmed."""
    from nsa.live.output_process import OutputSettings
    from robot.backend import torque_line
    from robot.errors import CommError

    gate = ProcessGate(_torque_on_refused_gate, rig.servo_names, OutputSettings(rate_hz=100.0, frame_period_s=1 / FPS))
    with pytest.raises(CommError, match=r"servo jaw \(id 4\): write torque_enable=1 failed"):
        gate.__enter__()
    assert gate.output.proc is None and gate.output.ring is None
    assert torque_line(gate.backend, rig.safety.safe_state, gate.torque_on) == \
        f"torque off: {len(rig.servos)}/{len(rig.servos)} servos confirmed"


def test_an_error_in_the_output_process_reaches_the_parent_by_name(rig):
    from nsa.live.output_process import OutputSettings

    gate = ProcessGate(_failing_gate, rig.servo_names, OutputSettings(rate_hz=100.0, frame_period_s=1 / FPS))
    with gate:
        out = gate.output
        out.start()
        neutral = np.array([s.neutral for s in rig.servos])
        with pytest.raises(OutputStopped, match="stopped on an error: the mock's cable came loose"):
            put_frames(out, neutral, 300)
    assert gate.output.proc is None
