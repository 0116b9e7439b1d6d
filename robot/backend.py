"""The Backend protocol: one interface for the MuJoCo rig, the Dynamixel bus and the test fakes.

Targets and state are in radians of joint angle, keyed by servo name (config/rig.toml).
Ticks never leave robot/dynamixel/.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Protocol, runtime_checkable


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
