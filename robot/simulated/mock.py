"""The device-level fake: an in-memory Backend that records every write and can inject faults.

It tracks targets ideally (a torqued servo is where it was last told to be) so tests and
``--backend mock`` runs can check exactly what reached the "servos".
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

from robot.backend import HARDWARE_ERROR_FLAGS, SafeExit, ServoState, TorqueReport
from robot.config import RigConfig
from robot.errors import CommError, RobotError, UnknownServoError

FAULT_KINDS = ("comm", "crash", *HARDWARE_ERROR_FLAGS)


@dataclass(frozen=True)
class WriteRecord:
    time: float
    targets: dict[str, float]


@dataclass
class _Injected:
    kind: str
    servo: str | None
    on: str            # connect | write | read
    remaining: int | None


class MockBackend(SafeExit):
    """In-memory Backend over a rig.

    ``writes`` holds every write_targets call (clock time, targets); ``torque`` the torque state
    per servo and ``torque_log`` its changes. :meth:`inject` arms a fault: ``comm`` (CommError
    naming the servo), ``crash`` (a RuntimeError, as from a bug), or a hardware-error kind
    (input_voltage, overheating, encoder, electrical_shock, overload: reported by read_state as
    the Dynamixel bit, with an overheating temperature for ``overheating``).
    """

    def __init__(self, rig: RigConfig, clock: Callable[[], float] = time.monotonic, *,
                 temperature_c: float = 35.0):
        self.rig = rig
        self.clock = clock
        self.writes: list[WriteRecord] = []
        self.torque: dict[str, bool] = {n: False for n in rig.servo_names}
        self.torque_report: TorqueReport | None = None
        self.torque_log: list[tuple[float, str, bool]] = []
        self.position: dict[str, float] = {s.name: s.neutral for s in rig.servos}
        self.velocity: dict[str, float] = {n: 0.0 for n in rig.servo_names}
        self.temperature: dict[str, float] = {n: temperature_c for n in rig.servo_names}
        self.hardware_error: dict[str, int] = {n: 0 for n in rig.servo_names}
        self.connected = False
        self.closed = False
        self._faults: list[_Injected] = []
        self._t_last: float | None = None

    @property
    def servo_names(self) -> tuple[str, ...]:
        return self.rig.servo_names

    # -- fault injection --
    def inject(self, kind: str, servo: str | None = None, *, on: str | None = None,
               count: int | None = None) -> None:
        """Arm a fault. ``on`` (connect | write | read) defaults to write for comm and crash and
        to read for hardware kinds; ``count`` limits how many calls fail (None: until cleared)."""
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {kind!r}; expected one of {', '.join(FAULT_KINDS)}")
        if servo is not None:
            self._check_names([servo])
        on = on or ("read" if kind in HARDWARE_ERROR_FLAGS else "write")
        if on not in ("connect", "write", "read"):
            raise ValueError(f"on: expected connect, write or read, got {on!r}")
        self._faults.append(_Injected(kind, servo, on, count))

    def clear_faults(self) -> None:
        self._faults.clear()
        self.hardware_error = {n: 0 for n in self.servo_names}

    def _fire(self, on: str) -> None:
        for f in list(self._faults):
            if f.on != on:
                continue
            if f.remaining is not None:
                f.remaining -= 1
                if f.remaining <= 0:
                    self._faults.remove(f)
            who = f"servo {f.servo} (id {self.rig.servo(f.servo).id})" if f.servo else "the bus"
            if f.kind == "comm":
                raise CommError(f"{who}: no status packet (injected by MockBackend)", servo=f.servo,
                                servo_id=self.rig.servo(f.servo).id if f.servo else None)
            if f.kind == "crash":
                raise RuntimeError(f"injected crash on {on}")
            names = [f.servo] if f.servo else list(self.servo_names)
            for n in names:
                self.hardware_error[n] |= HARDWARE_ERROR_FLAGS[f.kind]
                if f.kind == "overheating":
                    self.temperature[n] = self.rig.safety.max_temperature_c + 5.0

    def _check_names(self, names: Iterable[str]) -> list[str]:
        out = list(names)
        for n in out:
            if n not in self.torque:
                raise UnknownServoError(f"MockBackend: no servo named {n!r}; servos are "
                                        f"{', '.join(self.servo_names)}")
        return out

    def _require_connected(self) -> None:
        if not self.connected:
            raise CommError("MockBackend: not connected (call connect() first)")

    # -- Backend --
    def connect(self) -> None:
        if self.closed:
            raise RobotError("MockBackend: closed; make a new one")
        self._fire("connect")
        self.connected = True

    def _set_torque(self, names: Iterable[str] | None, on: bool) -> None:
        self._require_connected()
        for n in self._check_names(self.servo_names if names is None else names):
            if self.torque[n] != on:
                self.torque_log.append((self.clock(), n, on))
            self.torque[n] = on

    def enable_torque(self, names: Iterable[str] | None = None) -> None:
        self._set_torque(names, True)

    def disable_torque(self, names: Iterable[str] | None = None) -> None:
        self._set_torque(names, False)
        if names is None:
            off = tuple(n for n in self.servo_names if not self.torque[n])
            self.torque_report = TorqueReport(len(self.servo_names), off,
                                              tuple(n for n in self.servo_names if n not in off))

    def write_targets(self, targets: Mapping[str, float]) -> None:
        self._require_connected()
        self._check_names(targets)
        self._fire("write")
        now = self.clock()
        dt = None if self._t_last is None else now - self._t_last
        self.writes.append(WriteRecord(now, {k: float(v) for k, v in targets.items()}))
        for n, v in targets.items():
            if self.torque[n]:
                self.velocity[n] = (float(v) - self.position[n]) / dt if dt else 0.0
                self.position[n] = float(v)
        self._t_last = now

    def read_state(self, names: Iterable[str] | None = None) -> dict[str, ServoState]:
        self._require_connected()
        self._fire("read")
        return {n: ServoState(self.position[n], self.velocity[n], 0.0, self.temperature[n],
                              self.hardware_error[n])
                for n in self._check_names(self.servo_names if names is None else names)}

    def close(self) -> None:
        self.connected = False
        self.closed = True
