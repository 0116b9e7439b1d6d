"""The Backend protocol: one interface for the MuJoCo rig, the Dynamixel bus and the test fakes.

Targets and state are in radians of joint angle, keyed by servo name (config/rig.toml).
Ticks never leave robot/dynamixel/.
"""

from __future__ import annotations

import logging

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from robot.errors import RobotError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ServoState:
    position: float         # rad (joint angle)
    velocity: float         # rad/s
    current: float          # A
    temperature: float      # degC
    hardware_error: int     # Dynamixel hardware-error bit field (0 = none)


@runtime_checkable
class Backend(Protocol):
    """What every backend implements. Used as a context manager, it always leaves the servos
    in the configured safe state (torque off by default), on exit and on any exception."""

    @property
    def servo_names(self) -> tuple[str, ...]: ...

    def connect(self) -> None: ...

    def enable_torque(self, names: Iterable[str] | None = None) -> None: ...

    def disable_torque(self, names: Iterable[str] | None = None) -> None: ...

    def write_targets(self, targets: Mapping[str, float]) -> None: ...

    def read_state(self, names: Iterable[str] | None = None) -> dict[str, ServoState]: ...

    def close(self) -> None: ...

    def __enter__(self) -> "Backend": ...

    def __exit__(self, *exc: object) -> None: ...


# Hardware Error Status bits of the Dynamixel X series (address 70), named as the fault-policy
# keys of config/rig.toml. Every backend reports faults through ServoState.hardware_error with
# these bits, so the safety gate has one vocabulary.
HARDWARE_ERROR_BITS: dict[int, str] = {
    0x01: "input_voltage",
    0x04: "overheating",
    0x08: "encoder",
    0x10: "electrical_shock",
    0x20: "overload",
}
HARDWARE_ERROR_FLAGS: dict[str, int] = {v: k for k, v in HARDWARE_ERROR_BITS.items()}


def fault_kinds(hardware_error: int) -> list[str]:
    """The fault-policy kinds set in a hardware-error bit field (unknown bits -> 'hardware')."""
    kinds = [name for bit, name in HARDWARE_ERROR_BITS.items() if hardware_error & bit]
    if hardware_error & ~sum(HARDWARE_ERROR_BITS) & 0xFF:
        kinds.append("hardware")
    return kinds


@runtime_checkable
class KeepsAlive(Protocol):
    """A backend whose servos stop by themselves when the bus goes quiet (the Dynamixel Bus
    Watchdog): ``keep_alive()`` feeds it while no new targets come (the gate's ``tick``)."""

    def keep_alive(self) -> None: ...


@runtime_checkable
class WatchdogStops(Protocol):
    """A backend whose servos can stop by themselves (their Bus Watchdog fired: they did not hear
    the host for that long) and that finds them when it recovers them: ``watchdog_stops()`` gives
    each servo found stopped since the last call and where it stopped (rad), so that the gate goes
    on from there and not from where it last sent that servo. ``watchdog_recoveries``: every
    recovery so far (``at_s`` since connect, ``servos``, ``found``: "host_silent" | "check",
    ``silent_ms``, ``goal_writes`` sent before it), which the gate's stats report."""

    watchdog_recoveries: list[dict[str, Any]]

    def watchdog_stops(self) -> dict[str, float]: ...


@runtime_checkable
class BoundedReads(Protocol):
    """A backend whose state reads after a write can be told when the next write is due
    (``set_read_deadline``), so that a slow reply never delays it; ``marks`` time the phases of
    the last write (robot.dynamixel.backend.MARKS)."""

    marks: list[float]
    mark_names: tuple[str, ...]

    def set_read_deadline(self, t: float | None) -> None: ...


@dataclass(frozen=True)
class TorqueReport:
    """Which servos confirmed a torque-off (a backend that talks to servos fills it in)."""
    total: int
    confirmed: tuple[str, ...]
    unconfirmed: tuple[str, ...] = ()
    watchdog_ms: int | None = None  # the servos' bus watchdog, the backstop for the unconfirmed

    def line(self) -> str:
        """The final line of every safe stop: ``torque off: 18/18 servos confirmed``."""
        text = f"torque off: {len(self.confirmed)}/{self.total} servos confirmed"
        if self.unconfirmed:
            text += f"; not confirmed: {', '.join(self.unconfirmed)}"
            if self.watchdog_ms:
                text += f" (their bus watchdog stops them within {self.watchdog_ms} ms; power them off)"
        return text


def torque_line(backend: Any, safe_state: str, torque_on: bool | None = None) -> str:
    """The last line of a run: what is true of the torque. A backend that confirmed a torque-off
    says how many servos confirmed it; the MuJoCo rig has no servos to ask. ``torque_on``: whether
    the gate left torque on (None: not known), so that a safe state that keeps it (hold, neutral)
    is not reported as torque that was never switched on."""
    report = getattr(backend, "torque_report", None)
    if report is not None:
        return str(report.line())
    if hasattr(backend, "torque_report"):
        if safe_state != "torque_off" and torque_on:
            return f"torque left on: safety.safe_state is {safe_state!r} (the servos hold; power them off to release)"
        return "torque off: it was never switched on"
    if safe_state != "torque_off":
        return f"torque left on: safety.safe_state is {safe_state!r}"
    return f"torque off: {type(backend).__name__} is simulated (no servos to confirm it)"


class SafeExit:
    """The context-manager half of a hardware-like Backend: connect on entry; on exit, normal or
    by any exception, torque off when that is the rig's safe state, then close. A backend using it
    has ``rig``, ``connected``, ``connect``, ``disable_torque`` and ``close``."""

    rig: Any
    connected: bool

    def __enter__(self) -> Any:
        self.connect()  # type: ignore[attr-defined]
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            if self.connected and self.rig.safety.safe_state == "torque_off":
                self.disable_torque()  # type: ignore[attr-defined]
        except RobotError as e:
            log.error("%s: could not disable torque on exit: %s", type(self).__name__, e)
        finally:
            self.close()  # type: ignore[attr-defined]
