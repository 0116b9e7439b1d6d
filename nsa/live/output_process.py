"""The output side as a process of its own: it owns the servo bus and sends on its own deadline
clock, with no interpreter lock in common with synthesis.

The output thread (``nsa.live.output.MotionOutput``) needs the GIL for every command, and the
GIL's holder is a normal-priority thread that competing processes deschedule, so under load its
commands stalled for up to 130 ms (docs/results/latency.md). Here the frame loop's process hands
motion frames to a child process through shared memory (``FrameRing``: a seqlock per slot, no
pickling, no lock the child could wait on), and the child

- builds the gate itself from a picklable builder (``nsa.cli.build_gate`` bound to the rig and
  the port: the one place a backend is built), so the serial port is opened, used and closed in
  one process only; the joint limits and rate caps of ``robot.safety.SafetyGate`` are applied in
  the process that writes the bus, whatever the parent puts in the ring;
- runs at SCHED_FIFO with its memory locked where the OS allows it (a warning, and the stats
  say what it got, where not), and plays the frames through ``PlayoutSchedule`` and
  ``DeadlineSender`` exactly as the thread does (interpolation, the gate's watchdog, a stalled
  frame loop eased to neutral by that watchdog);
- watches its parent: the parent gone (its pid changed) or its heartbeat older than
  ``heartbeat_timeout_s`` -> torque off and the rig's safe stop, then it exits. A latched gate
  fault stops it the same way (the fault is sent to the parent first).

The parent (``OutputProcess``, behind ``ProcessGate``, the Gate the frame loop is given) checks
on every pass of its loop that the child is alive and ticking: a child that died, or whose own
heartbeat is older than the timeout (it is killed then, so the bus is never half-owned), stops
the session with ``OutputStopped``; the parent never opens the port itself. The servos' Bus
Watchdog (armed by the child's connect) stops them within ``safety.bus_watchdog_ms`` when no
process is left sending.

Ctrl-C and a closed terminal (SIGINT, SIGHUP) reach the whole process group: the child ignores
both and stops when the parent asks (the parent's normal stop path) or when the parent goes
silent. SIGTERM asks it to stop safely. The child and multiprocessing's resource tracker are
started with SIGHUP blocked (``_hangup_blocked``): the tracker ignores only SIGINT and SIGTERM
itself, and a hangup that killed it (or the child before it got to its handlers) left the
parent's safe stop with no process owning the bus, torque on.

The slots are written and read with plain stores through numpy: the seqlock needs stores to be
seen in order, which x86-64 guarantees; on a weakly ordered CPU a torn frame is possible in
principle (one frame, bounded by the gate like any other).
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import logging
import multiprocessing as mp
import os
import pickle
import signal
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import numpy as np

from nsa.live.cycle_trace import CycleTrace
from nsa.live.output import (REST_FRAME, SWITCH_INTERVAL_S, DeadlineSender, FrameLoopPriority, OutputStopped,
                             PlayoutSchedule, try_mlockall, try_realtime_priority)
from nsa.live.ports import Fault

log = logging.getLogger(__name__)

# Parent heartbeat (written on every pass of the frame loop, ~2.7 ms apart) older than this:
# the parent hangs (stopped, deadlocked), and the child stops safely. Well above the longest
# stall of a loaded frame loop (~0.5 s measured), so load alone never stops a show; a frame
# loop that stalls for less is covered by the gate's watchdog (neutral after watchdog_ms).
HEARTBEAT_TIMEOUT_S = 1.0
# How long the parent waits for the child to connect and switch torque on, and to stop safely.
READY_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 15.0
SLOTS = 16            # frames in the ring: the child reads every ~5-10 ms, 16 frames are 267 ms
CHILD_PRIORITY = 30   # SCHED_FIFO priority of the output process (the frame loop's thread had 10)
# Where the output process writes its tick trace (nsa.live.cycle_trace, .npz) when set: for a
# benchmark joining it with time stamps taken at the bus.
TRACE_ENV = "NSA_OUTPUT_TRACE"

_CTL = 8              # int64 control words
_HEAD, _STOP, _STATE = range(3)
_CLK = 4              # float64 clocks
_PARENT_BEAT, _CHILD_BEAT = range(2)
_READY = 1


class FrameRing:
    """Motion frames in shared memory. The parent ``put``s frame k (rad, servo order) with its
    arrival time; the child ``read_new``s every frame published since its last read. Slot
    ``s % SLOTS`` of the s-th frame is bracketed by its sequence word (odd while written, 2s+2
    when done), so a reader that was lapped sees a torn slot and skips it."""

    def __init__(self, n_servos: int, name: str | None = None, slots: int = SLOTS):
        self.n, self.slots = int(n_servos), int(slots)
        size = 8 * (_CTL + _CLK + 3 * self.slots + self.slots * self.n)
        self.shm = SharedMemory(name=name, create=name is None, size=size if name is None else 0)
        self.owner = name is None
        buf = self.shm.buf
        off = 0

        def take(dtype: type, count: int) -> np.ndarray:
            nonlocal off
            a = np.ndarray((count,), dtype=dtype, buffer=buf, offset=off)
            off += 8 * count
            return a

        self.ctl = take(np.int64, _CTL)
        self.clk = take(np.float64, _CLK)
        self.seq = take(np.int64, self.slots)
        self.k = take(np.int64, self.slots)
        self.t = take(np.float64, self.slots)
        self.q = take(np.float64, self.slots * self.n).reshape(self.slots, self.n)
        if self.owner:
            self.ctl[:] = 0
            self.clk[:] = time.monotonic()
            self.seq[:] = 0
        self.torn = 0

    @property
    def name(self) -> str:
        return self.shm.name

    def put(self, k: int, q: np.ndarray, t: float) -> None:
        s = int(self.ctl[_HEAD])
        i = s % self.slots
        self.seq[i] = 2 * s + 1
        self.k[i], self.t[i] = k, t
        self.q[i] = q
        self.seq[i] = 2 * s + 2
        self.ctl[_HEAD] = s + 1

    def read_new(self, since: int) -> tuple[list[tuple[int, np.ndarray, float]], int]:
        """The frames published from number ``since`` on (at most the ring's worth), and the
        number to read from next time."""
        head = int(self.ctl[_HEAD])
        out = []
        for s in range(max(since, head - self.slots), head):
            i = s % self.slots
            before = int(self.seq[i])
            k, t, q = int(self.k[i]), float(self.t[i]), self.q[i].copy()
            if before != 2 * s + 2 or int(self.seq[i]) != before:
                self.torn += 1   # overwritten while read: the parent lapped the reader
                continue
            out.append((k, q, t))
        return out, head

    def beat(self, which: int) -> None:
        self.clk[which] = time.monotonic()

    def age(self, which: int) -> float:
        return time.monotonic() - float(self.clk[which])

    def close(self, unlink: bool = False) -> None:
        """Detach; the owner (or, with ``unlink``, the reader whose owner is dead) removes it."""
        # the numpy views hold exports of the buffer: drop them before closing it
        del self.ctl, self.clk, self.seq, self.k, self.t, self.q
        self.shm.close()
        if self.owner or unlink:
            self.shm.unlink()


@dataclass(frozen=True)
class OutputSettings:
    """What the output process runs at (config/live.toml [output], the bank's frame period)."""
    rate_hz: float
    frame_period_s: float
    delay_s: float = 0.0
    realtime_priority: bool = True
    heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S
    bus_watchdog_ms: float | None = None   # the servos' own watchdog (safety.bus_watchdog_ms)
    # what the last line says when the child was lost before it could report its torque-off
    # (robot.backend.TorqueReport with every servo unconfirmed, built by the CLI)
    torque_unconfirmed: Any = None
    log_level: int = logging.WARNING


# -- the child ----------------------------------------------------------------------------------
#: modules whose exceptions carry only their message, so they cross the pipe as they are and the
#: parent raises the child's own error (the CLI's one-line message and exit code)
_CROSSING_ERRORS = ("builtins", "nsa", "robot")


def _crossable(e: BaseException) -> BaseException:
    """``e`` itself when it can cross the pipe to the parent, else its type and text."""
    if type(e).__module__.split(".")[0] in _CROSSING_ERRORS:
        return e
    return OutputStopped(f"{type(e).__name__}: {e}")


def _child_priority(realtime: bool) -> dict[str, Any]:
    """SCHED_FIFO and locked memory where allowed; what was granted, for the stats."""
    if not realtime:
        return {"policy": "SCHED_OTHER", "fifo_priority": None, "mlockall": False, "requested": False}
    fifo = try_realtime_priority(CHILD_PRIORITY)
    locked = try_mlockall()
    if not fifo:
        log.warning("the output process could not get SCHED_FIFO (needs root, CAP_SYS_NICE or an rtprio "
                    "limit): it runs at normal priority, and the bus cadence will suffer under load")
    if not locked:
        log.warning("the output process could not lock its memory (mlockall): a page-in may delay a command")
    return {"policy": "SCHED_FIFO" if fifo else "SCHED_OTHER", "fifo_priority": CHILD_PRIORITY if fifo else None,
            "mlockall": locked, "requested": True}


def serve(build: Callable[[], Any], ring_name: str, n_servos: int, settings: OutputSettings,
          conn: Connection, parent_pid: int) -> None:
    """The output process's main: build the gate, connect, say ready, play the ring until asked
    to stop or the parent is lost, leave the safe state, report."""
    logging.basicConfig(level=settings.log_level, format="nsa output: %(levelname)s %(message)s")
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent decides the stop on Ctrl-C
    signal.signal(signal.SIGHUP, signal.SIG_IGN)   # and on a closed terminal
    stop_asked = {"term": False}

    def on_term(signum: int, frame: object) -> None:
        stop_asked["term"] = True

    signal.signal(signal.SIGTERM, on_term)
    ring = FrameRing(n_servos, name=ring_name)
    priority = _child_priority(settings.realtime_priority)
    report: dict[str, Any] = {"priority": priority, "reason": None}
    gate: Any = None
    try:
        gate, _ = build()
        schedule = PlayoutSchedule(settings.frame_period_s, settings.delay_s)
        trace = CycleTrace(mark_names=getattr(gate, "cycle_mark_names", ()))
        sender = DeadlineSender(gate, settings.rate_hz, schedule, trace=trace, idle=_Collector())
        with gate:   # connect, check the servos, torque on (Bus Watchdog armed)
            # what was built so far is never collected, and the collector runs only in a
            # tick's slack (_Collector): never in the middle of a tick
            gc.freeze()
            gc.disable()
            ring.beat(1)
            ring.ctl[_STATE] = _READY
            conn.send(("ready", {"pid": os.getpid(), "priority": priority}))
            since = 0
            frames = 0

            def poll() -> bool:
                nonlocal since, frames
                ring.beat(1)
                new, since = ring.read_new(since)
                for k, q, t in new:
                    schedule.put(k, q, t)
                    frames += k != REST_FRAME
                if ring.ctl[_STOP] or stop_asked["term"]:
                    report["reason"] = "stop"
                elif os.getppid() != parent_pid:
                    report["reason"] = "parent died"
                elif ring.age(0) > settings.heartbeat_timeout_s:
                    report["reason"] = f"no heartbeat from the parent for {settings.heartbeat_timeout_s:g} s"
                return report["reason"] is None

            steal0, delay0 = _steal_s(), _run_delay_s()
            try:
                sender.run(poll)
            finally:
                gc.enable()
                trace.close()
            report["cycles"] = {**trace.summary(sender.period), "steal_s": _steal_s() - steal0,
                                "run_delay_s": _run_delay_s() - delay0}
            if os.environ.get(TRACE_ENV):
                trace.save(os.environ[TRACE_ENV])
            if gate.fault is not None:
                report["reason"] = report["reason"] or "fault"
                _send(conn, ("fault", gate.fault))
            if report["reason"] not in ("stop", "fault"):
                # nobody is in control any more: torque off now, whatever the rig's safe state
                log.error("%s: torque off and stopping", report["reason"])
                gate.disable_torque()
            report.update(output=sender.stats(), frames_received=frames, torn_reads=ring.torn,
                          bus=_bus_stats(gate))
    except BaseException as e:  # noqa: BLE001 - reported to the parent; the gate has left its safe state
        report["error"] = _crossable(e)
        if ring.ctl[_STATE] != _READY:
            _send(conn, ("error", report["error"]))
    finally:
        if gate is not None:
            report["gate_stats"] = gate.stats.as_dict()
            report["fault"] = gate.fault
            report["torque_report"] = getattr(getattr(gate, "backend", None), "torque_report", None)
            report["torque_on"] = bool(getattr(gate, "torque_on", False))  # a safe state that keeps it
        _send(conn, ("done", report))
        # a parent killed (SIGKILL) cannot unlink the ring it made: the child does, else Python's
        # resource tracker warns of a "leaked shared_memory" object when the session is over
        ring.close(unlink=report["reason"] == "parent died")


class _Collector:
    """The output process runs with the collector off; this collects the young generations in
    a tick's slack, once a second, so that cyclic garbage cannot pile up over a long show."""

    def __init__(self, every_s: float = 1.0, needs_s: float = 0.003):
        self.every_s, self.needs_s = every_s, needs_s
        self._last = time.monotonic()

    def __call__(self, left_s: float) -> None:
        now = time.monotonic()
        if left_s >= self.needs_s and now - self._last >= self.every_s:
            gc.collect(1)
            self._last = now


def _steal_s() -> float:
    """CPU time the hypervisor has stolen from this machine (all CPUs, /proc/stat)."""
    try:
        with open("/proc/stat") as f:
            return int(f.readline().split()[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _run_delay_s() -> float:
    """Time this process has spent runnable but not running (/proc/self/schedstat)."""
    try:
        with open("/proc/self/schedstat") as f:
            return int(f.read().split()[1]) * 1e-9
    except (OSError, IndexError, ValueError):
        return float("nan")


def _bus_stats(gate: Any) -> dict[str, Any] | None:
    """The bus's own counts (robot.dynamixel.bus.BusStats) and the reads postponed for time."""
    backend = getattr(gate, "backend", None)
    stats = getattr(getattr(backend, "bus", None), "stats", None)
    if stats is None:
        return None
    return {**stats.as_dict(), "reads_postponed": getattr(backend, "reads_postponed", 0)}


def _send(conn: Connection, msg: tuple[str, Any]) -> None:
    try:
        conn.send(msg)
    except (OSError, pickle.PicklingError) as e:   # the parent is gone, or a part does not pickle
        log.debug("could not report %s to the parent: %s", msg[0], e)


# -- the parent ---------------------------------------------------------------------------------
@contextlib.contextmanager
def _hangup_blocked() -> Iterator[None]:
    """SIGHUP blocked in this thread while processes are spawned: a blocked signal stays blocked
    across fork and exec, and neither the resource tracker nor the child unblocks it (the child
    ignores it once its handlers are set). A hangup that arrives meanwhile is delivered here
    when the block ends."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGHUP})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


class OutputProcess:
    """The frame loop's side: ``launch()`` (the gate's entry: the child connects and switches
    torque on), ``start()``, then ``put(k, q)`` per motion frame and ``check()`` on every pass,
    ``stop()`` at the end; ``stats()`` for the record. The same calls as ``MotionOutput``."""

    def __init__(self, build: Callable[[], Any], servo_names: tuple[str, ...], settings: OutputSettings):
        self.build = build
        self.servo_names = tuple(servo_names)
        self.settings = settings
        self.ring: FrameRing | None = None
        self.proc: Any = None
        self._conn: Connection | None = None
        self.ready: dict[str, Any] | None = None
        self.report: dict[str, Any] | None = None
        self.fault: Fault | None = None
        self.lost: str | None = None     # why the child was lost, if it was
        self.frame_loop = FrameLoopPriority()
        self._switch: float | None = None

    def launch(self) -> None:
        ctx = mp.get_context("spawn")   # a fresh interpreter: none of the parent's threads or models
        with _hangup_blocked():   # inherited by the resource tracker the ring starts, and the child
            self.ring = FrameRing(len(self.servo_names))
            here, there = ctx.Pipe(duplex=False)
            self._conn = here
            s = dataclasses.replace(self.settings, log_level=logging.getLogger().getEffectiveLevel())
            self.proc = ctx.Process(target=serve, name="nsa-output",
                                    args=(self.build, self.ring.name, len(self.servo_names), s, there, os.getpid()),
                                    daemon=False)
            self.proc.start()
        there.close()
        try:
            self._wait_ready(here)
        except BaseException:   # Ctrl-C while it connects: let it stop safely (or kill it)
            if self.proc is not None:
                self.stop()
            raise

    def _wait_ready(self, here: Connection) -> None:
        assert self.ring is not None and self.proc is not None
        t_end = time.monotonic() + READY_TIMEOUT_S
        while True:
            self.ring.beat(0)   # the child connects for a while: it must not take us for gone
            if here.poll(0.05):
                kind, body = here.recv()
                if kind == "ready":
                    self.ready = body
                    return
                if kind == "error":
                    self._await_report(here)
                    self._reap()
                    raise body
                self._handle(kind, body)
            elif not self.proc.is_alive() or time.monotonic() > t_end:
                what = "did not get ready" if self.proc.is_alive() else f"exited ({self.proc.exitcode})"
                self._kill()
                raise OutputStopped(f"the output process {what} before connecting the servos")

    def _await_report(self, here: Connection) -> None:
        """After the child's start failed: its last report (sent once its gate has left the safe
        state), which says what is true of the torque. A start that switched some servos on and
        then failed was told as "torque off: it was never switched on" without it."""
        assert self.proc is not None
        t_end = time.monotonic() + STOP_TIMEOUT_S
        while self.report is None and time.monotonic() < t_end:
            if here.poll(0.05):
                try:
                    self._handle(*here.recv())
                except EOFError:
                    return
            elif not self.proc.is_alive():
                return

    def _handle(self, kind: str, body: Any) -> None:
        if kind == "fault":
            self.fault = body
        elif kind == "done":
            self.report = body
            self.fault = self.fault or body.get("fault")

    def poll_messages(self) -> None:
        conn = self._conn
        while conn is not None and not conn.closed and conn.poll(0):
            try:
                self._handle(*conn.recv())
            except (EOFError, OSError):
                conn.close()

    def start(self) -> None:
        """Raise the frame loop's priority (the onset path) while the session runs."""
        if self.settings.realtime_priority:
            self.frame_loop.raise_()
            # a real-time frame loop waiting for the GIL gets it within this, not 5 ms
            self._switch = sys.getswitchinterval()
            sys.setswitchinterval(min(self._switch, SWITCH_INTERVAL_S))

    def put(self, k: int, q: np.ndarray) -> None:
        assert self.ring is not None
        self.ring.put(k, q, time.monotonic())
        self.ring.beat(0)

    def check(self) -> None:
        """Beat the heartbeat; raise ``OutputStopped`` if the child died or stopped ticking
        (a hung child is killed first, so the bus is not half-owned)."""
        ring = self.ring
        if ring is None or self.proc is None:
            return
        ring.beat(0)
        if self.lost is None:
            if not self.proc.is_alive():
                self.poll_messages()
                rep = self.report or {}
                if "error" in rep:
                    self.lost = f"the output process (pid {self.proc.pid}) stopped on an error: {rep['error']}"
                elif rep.get("reason") not in ("stop", "fault"):
                    self.lost = f"the output process (pid {self.proc.pid}) died (exit code {self.proc.exitcode})"
            elif ring.age(1) > self.settings.heartbeat_timeout_s:
                self.lost = (f"the output process (pid {self.proc.pid}) stopped ticking for "
                             f"{ring.age(1):.1f} s; killed it")
                self._kill()
        if self.lost is not None:
            w = self.settings.bus_watchdog_ms
            raise OutputStopped(f"{self.lost}: the servos' bus watchdog stops them"
                                + (f" within {w:g} ms" if w else "") + "; torque is not confirmed")

    def stop(self) -> None:
        """Ask the child to stop safely (torque off per the rig) and wait for its report."""
        self.frame_loop.restore()
        if self._switch is not None:
            sys.setswitchinterval(self._switch)
            self._switch = None
        if self.proc is None:
            return
        assert self.ring is not None
        self.ring.ctl[_STOP] = 1
        t_end = time.monotonic() + STOP_TIMEOUT_S
        while self.report is None and self.proc.is_alive() and time.monotonic() < t_end:
            if self._conn is not None and not self._conn.closed and self._conn.poll(0.05):
                self.poll_messages()
        self.proc.join(max(0.0, t_end - time.monotonic()))
        self.poll_messages()
        if self.proc.is_alive():
            log.error("the output process did not stop within %g s: killed it (the servos' bus watchdog "
                      "stops them)", STOP_TIMEOUT_S)
        self._reap()

    def _kill(self) -> None:
        if self.proc is not None and self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5.0)

    def _reap(self) -> None:
        self._kill()
        if self._conn is not None:
            self._conn.close()
        if self.ring is not None:
            self.ring.close()
            self.ring = None
        self.proc = None

    def stats(self) -> dict[str, Any]:
        """The thread's keys (``MotionOutput.stats``), plus: ``mode`` "process", ``priority``
        (what the child got), ``frames_received``, ``torn_reads``, ``stop`` (why it stopped),
        ``cycles`` (every interval over 25 ms between goal writes and its cause, with the CPU
        stolen by the host and this process's run delay over the run: nsa.live.cycle_trace),
        ``bus`` (the bus's counts, reads cut by their deadline or postponed for time)."""
        rep = self.report or {}
        prio = (self.ready or {}).get("priority") or rep.get("priority") or {}
        out = dict(rep.get("output") or {})
        out.update(cycles=rep.get("cycles"), bus=rep.get("bus"))
        out.update(realtime_priority=prio.get("policy") == "SCHED_FIFO",
                   frame_loop_nice=self.frame_loop.nice, frame_loop_priority=self.frame_loop.policy,
                   mode="process", priority=prio, frames_received=rep.get("frames_received"),
                   torn_reads=rep.get("torn_reads"), stop=self.lost or rep.get("reason"))
        if "error" in rep:
            out["error"] = str(rep["error"])
        return out


@dataclass
class _RemoteStats:
    """The child gate's ``SafetyStats``, as it reported them at the end (zeros until then)."""
    report: Mapping[str, Any] = field(default_factory=dict)

    @property
    def watchdog_trips(self) -> int:
        return int(self.report.get("watchdog_trips", 0))

    def as_dict(self) -> dict[str, Any]:
        return dict(self.report)


class _RemoteBackend:
    """What the CLI's last line needs of the backend: which servos confirmed the torque-off."""

    def __init__(self, owner: OutputProcess):
        self._owner = owner

    @property
    def torque_report(self) -> Any:
        rep = self._owner.report or {}
        if rep.get("torque_report") is not None or self._owner.ready is None:
            return rep.get("torque_report")
        if rep.get("torque_on"):  # it ended and left torque on (safety.safe_state hold or neutral)
            return None
        return self._owner.settings.torque_unconfirmed   # it switched torque on and was lost

    def read_state(self, names: Any = None) -> Any:
        raise OutputStopped("the servos are read in the output process")


class ProcessGate:
    """The Gate the frame loop is given when the output process owns the bus: entering it starts
    the child (connect, checks, torque on), leaving it stops the child safely; ``fault`` is the
    child gate's latched fault; ``output`` is what the frame loop puts frames into."""

    def __init__(self, build: Callable[[], Any], servo_names: tuple[str, ...], settings: OutputSettings):
        self.output = OutputProcess(build, servo_names, settings)
        self.backend = _RemoteBackend(self.output)
        self._mode = "idle"

    @property
    def servo_names(self) -> tuple[str, ...]:
        return self.output.servo_names

    @property
    def torque_on(self) -> bool:
        """Whether the child's gate left torque on when it ended (the torque line's question)."""
        return bool((self.output.report or {}).get("torque_on"))

    @property
    def mode(self) -> str:
        return "fault" if self.fault is not None and self._mode == "running" else self._mode

    @property
    def fault(self) -> Fault | None:
        self.output.poll_messages()
        return self.output.fault

    @property
    def stats(self) -> _RemoteStats:
        return _RemoteStats((self.output.report or {}).get("gate_stats") or {})

    def send(self, targets: Mapping[str, float]) -> dict[str, float]:
        raise OutputStopped("frames go to the output process through ProcessGate.output.put()")

    def send_array(self, q: np.ndarray) -> np.ndarray:
        raise OutputStopped("frames go to the output process through ProcessGate.output.put()")

    def tick(self) -> dict[str, float]:
        self.output.check()
        return {}

    def __enter__(self) -> ProcessGate:
        self.output.launch()
        self._mode = "running"
        return self

    def __exit__(self, *exc: object) -> None:
        self.output.stop()
        self._mode = "closed"
