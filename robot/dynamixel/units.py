"""Radians of joint angle <-> Dynamixel ticks, per servo: direction, offset and calibration.

A servo's zero tick is the tick at joint angle 0. Without calibration the horn is assumed
centred (joint 0 at the middle tick, 2048); a calibration records the tick read at the joint's
neutral pose and moves the zero so that neutral maps onto it.
"""

from __future__ import annotations

from dataclasses import dataclass

from robot.config import ServoConfig
from robot.dynamixel.tables import ModelSpec


@dataclass(frozen=True)
class ServoUnits:
    direction: int
    zero_tick: float
    ticks_per_rad: float
    velocity_unit: float
    current_unit_a: float | None

    @classmethod
    def for_servo(cls, servo: ServoConfig, spec: ModelSpec, neutral_tick: int | None = None) -> "ServoUnits":
        zero = spec.resolution / 2 if neutral_tick is None else \
            neutral_tick - servo.direction * servo.neutral * spec.ticks_per_rad
        return cls(servo.direction, float(zero), spec.ticks_per_rad, spec.velocity_unit, spec.current_unit_a)

    def to_ticks(self, angle: float) -> int:
        return int(round(self.zero_tick + self.direction * angle * self.ticks_per_rad))

    def to_rad(self, ticks: int) -> float:
        return self.direction * (ticks - self.zero_tick) / self.ticks_per_rad

    def velocity_to_rad_s(self, raw: int) -> float:
        return self.direction * raw * self.velocity_unit

    def current_to_a(self, raw: int) -> float:
        return float("nan") if self.current_unit_a is None else raw * self.current_unit_a


def signed(value: int, size: int) -> int:
    """Two's complement of a register value of ``size`` bytes."""
    bits = 8 * size
    return value - (1 << bits) if value & (1 << (bits - 1)) else value

