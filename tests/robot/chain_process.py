"""A simulated chain served on a pty from its own process, for end-to-end tests whose host
(``nsa replay``) keeps the bus's deadlines.

Served from a thread of the test process, the chain's Python work shares that process's
interpreter: its garbage collector walks the whole pytest heap (the banks, clips and chains of
every test so far) and the thread waits for the interpreter lock, so beside CPU hogs its replies
came late ("no usable reply" during a replay) although its thread ran at SCHED_FIFO. A spawned
process holds one chain and nothing else, as ``nsa servo simulate`` does for a user.

``with ChainProcess() as (chain, pty):`` gives a ``chain`` whose ``servo(id)`` and ``servos``
reach the child's servos (attribute reads, writes and method calls are forwarded; each read is
the servo brought up to the chain's clock, as ``SimChain.servo`` gives it), ``get(name)`` reads
an attribute of the chain itself, and a ``pty`` with ``path`` and, after the block, ``error``.
``ChainProcess(make)`` serves the chain ``make()`` builds (a module-level function, so that it
pickles): ``torque_chain`` for a chain that keeps every torque-on, ``silent_torque_on_chain`` for
one whose jaw sends no status packet for its torque-on.
"""

from __future__ import annotations

import multiprocessing
import threading
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from robot.config import load_rig
from robot.dynamixel.tables import Reg
from robot.simulated.chain import SimChain

_METHOD = "<method>"
_TIMEOUT = 30.0  # s for a reply from the child (its start included); far above what it needs


class TorqueChain(SimChain):
    """The chain, keeping every torque-on a servo accepted: (id, its Bus Watchdog register then,
    chain time)."""

    def __init__(self, *a: Any, **k: Any):
        super().__init__(*a, **k)
        self.torque_ons: list[tuple[int, int, float]] = []
        self._lock = threading.Lock()

    def _write(self, servo: Any, addr: int, data: bytes) -> int:
        was = servo.torque
        err = super()._write(servo, addr, data)
        if not err and not was and servo.torque:
            with self._lock:
                self.torque_ons.append((servo.id, servo.get(Reg.BUS_WATCHDOG), self.now))
        return err


def default_chain() -> SimChain:
    return SimChain.from_rig(load_rig())


def silent_torque_on_chain() -> SimChain:
    """The chain, with jaw (id 4) sending no status packet for a write of Torque Enable = 1 (it
    does switch on: a lost reply, the worst case for the host)."""
    chain = SimChain.from_rig(load_rig())
    chain.lose_write_status(4, Reg.TORQUE_ENABLE, 1)
    return chain


def torque_chain() -> TorqueChain:
    return TorqueChain.from_rig(load_rig())


def _serve(conn: Connection, make: Callable[[], SimChain]) -> None:
    from robot.simulated.pty import PtyChain

    chain = make()
    with PtyChain(chain) as pty:
        conn.send(pty.path)
        while True:
            op, *args = conn.recv()
            if op == "stop":
                break
            try:
                if op == "ids":
                    out: Any = sorted(chain.servos)
                elif op == "chain":
                    out = getattr(chain, args[0])
                elif op == "get":
                    out = getattr(chain.servo(args[0]), args[1])
                    if callable(out):  # a method: called in the child (see RemoteServo)
                        out = _METHOD
                elif op == "set":
                    setattr(chain.servo(args[0]), args[1], args[2])
                    out = None
                else:  # "call"
                    out = getattr(chain.servo(args[0]), args[1])(*args[2])
                conn.send(("ok", out))
            except Exception as e:  # noqa: BLE001 - handed to the test, which raises it
                conn.send(("error", e))
    conn.send(None if pty.error is None else repr(pty.error))


class RemoteServo:
    def __init__(self, process: "ChainProcess", dxl_id: int):
        object.__setattr__(self, "_process", process)
        object.__setattr__(self, "_id", dxl_id)

    def __getattr__(self, name: str) -> Any:
        value = self._process.ask("get", self._id, name)
        if isinstance(value, str) and value == _METHOD:
            return lambda *args: self._process.ask("call", self._id, name, args)
        return value

    def __setattr__(self, name: str, value: Any) -> None:
        self._process.ask("set", self._id, name, value)


class RemoteChain:
    def __init__(self, process: "ChainProcess"):
        self._process = process

    def servo(self, dxl_id: int) -> RemoteServo:
        return RemoteServo(self._process, dxl_id)

    @property
    def servos(self) -> dict[int, RemoteServo]:
        return {i: RemoteServo(self._process, i) for i in self._process.ask("ids")}

    def get(self, name: str) -> Any:
        return self._process.ask("chain", name)


class ChainProcess:
    def __init__(self, make: Callable[[], SimChain] = default_chain) -> None:
        ctx = multiprocessing.get_context("spawn")  # not fork: a fork would copy the pytest heap
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, make), name="chain-process", daemon=True)
        self.path = ""
        self.error: str | None = None

    def ask(self, op: str, *args: Any) -> Any:
        self._conn.send((op, *args))
        if not self._conn.poll(_TIMEOUT):
            raise TimeoutError(f"the chain process did not answer {op!r} in {_TIMEOUT:.0f} s")
        status, out = self._conn.recv()
        if status == "error":
            raise out
        return out

    def __enter__(self) -> tuple[RemoteChain, "ChainProcess"]:
        self._proc.start()
        if not self._conn.poll(_TIMEOUT):
            self._proc.kill()
            raise TimeoutError(f"the chain process did not start in {_TIMEOUT:.0f} s")
        self.path = self._conn.recv()
        return RemoteChain(self), self

    def __exit__(self, *exc: object) -> None:
        try:
            self._conn.send(("stop",))
            if self._conn.poll(_TIMEOUT):
                self.error = self._conn.recv()
        finally:
            self._proc.join(timeout=5.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join()
