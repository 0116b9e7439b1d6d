"""Serve a SimChain on a pseudo-terminal (``nsa servo simulate``), so any program (``nsa servo
scan --port /dev/pts/N``, the real SDK, a serial terminal) can talk to simulated servos as to a
USB adapter.

A thread reads the pty master, lets the chain answer, and writes each status packet back when
its last byte would have arrived at the baud (real time). The baud the host set on the slave
is read back with termios: a mismatch gets no answer, as on a real bus.
"""

from __future__ import annotations

import os
import select
import termios
import threading
import time
import tty
from collections.abc import Callable
from typing import Any

from robot.config import RigConfig
from robot.errors import CommError
from robot.simulated.chain import SimChain

_SPEEDS = {getattr(termios, f"B{b}"): b for b in (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000,
                                                  576000, 921600, 1000000, 1152000, 1500000, 2000000, 2500000,
                                                  3000000, 3500000, 4000000) if hasattr(termios, f"B{b}")}


# SCHED_FIFO priority of a realtime server: above everything the host runs (the nsa output
# process is 30), as servo hardware is never descheduled by the host's load.
PRIORITY = 50


class PtyChain:
    """``with PtyChain(chain) as pty: ... pty.path ...`` (or start()/stop())."""

    def __init__(self, chain: SimChain, *, realtime: bool = True, log_replies: bool = False):
        """``realtime``: serve at SCHED_FIFO ``PRIORITY`` where the OS allows it, so that the
        host's load delays the simulated servos no more than it would delay real ones; on by
        default, since nsa replay and live drive the bus at SCHED_FIFO themselves (a host at real-time
        priority beside a simulated chain at normal priority starved it: "no servo answers" in 9 of 9
        replays beside two CPU hogs); ``realtime_granted`` says whether it was.
        ``log_replies``: keep (when due, when written: CLOCK_MONOTONIC s, bytes) of every status
        packet in ``replies``, to tell a late rig from a late host."""
        self.chain = chain
        self.realtime = realtime
        self.realtime_granted = False
        self.replies: list[tuple[float, float, int]] | None = [] if log_replies else None
        self.path = ""
        self._master = self._slave = -1
        self._stop = threading.Event()
        self._serving = threading.Event()  # set once the thread has asked for its priority
        self._thread: threading.Thread | None = None
        self._t0 = 0.0
        self.error: BaseException | None = None

    def start(self) -> "PtyChain":
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no line discipline: bytes pass unchanged
        self.path = os.ttyname(self._slave)
        self._t0 = time.monotonic() - self.chain.now
        self._thread = threading.Thread(target=self._serve, name=f"pty-chain {self.path}", daemon=True)
        self._thread.start()
        self._serving.wait(timeout=2.0)  # so realtime_granted is known when start() returns
        return self

    def clock(self) -> float:
        return time.monotonic() - self._t0

    def _host_baud(self) -> int | None:
        try:
            return _SPEEDS.get(termios.tcgetattr(self._slave)[5])
        except termios.error:
            return None

    def _serve(self) -> None:
        if self.realtime:
            try:  # pid 0: this thread only (Linux schedules threads, not processes)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PRIORITY))
                self.realtime_granted = True
            except (AttributeError, OSError):
                pass
        self._serving.set()
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([self._master], [], [], 0.02)
                self.chain.advance_to(self.clock())
                if not ready:
                    continue
                data = os.read(self._master, 4096)
                if not data:
                    continue
                for t_arrive, reply in self.chain.process(data, self._host_baud()):
                    delay = t_arrive - self.clock()
                    if delay > 0:
                        time.sleep(delay)
                    os.write(self._master, reply)
                    if self.replies is not None:
                        self.replies.append((t_arrive + self._t0, time.monotonic(), len(reply)))
        except OSError as e:  # the pty went away under us: report it, do not hang the host
            if not self._stop.is_set():
                self.error = e

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            if fd >= 0:
                os.close(fd)
        self._master = self._slave = -1

    def __enter__(self) -> "PtyChain":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def serve(rig: RigConfig, baud: int | None = None, duration: float | None = None,
          announce: Callable[[str], None] = print) -> dict[str, Any]:
    """Serve a simulated chain of the rig's servos on a pty until Ctrl-C (or ``duration`` s), at
    real-time priority where the OS grants it: at normal priority a loaded host delays the
    simulated servos' replies as no real servo's are, and nsa live / replay then see a bus that
    stopped answering."""
    chain = SimChain.from_rig(rig, baud)
    with PtyChain(chain, realtime=True) as pty:
        priority = "real-time priority" if pty.realtime_granted else \
            "normal priority: under load its replies come late (real-time needs root, CAP_SYS_NICE or an rtprio limit)"
        announce(f"simulated chain of {len(chain.servos)} servos at {pty.path} ({chain.baudrate} baud, {priority}); "
                 f"use --port {pty.path}; Ctrl-C to stop")
        t_end = None if duration is None else time.monotonic() + duration
        try:
            while t_end is None or time.monotonic() < t_end:
                time.sleep(0.1)
                if pty.error:
                    raise CommError(f"the simulated chain on {pty.path} stopped: {pty.error}")
        except KeyboardInterrupt:
            pass
        return {"port": pty.path, "packets": dict(chain.stats.packets), "bytes_in": chain.stats.bytes_in,
                "bytes_out": chain.stats.bytes_out, "ok": True}
