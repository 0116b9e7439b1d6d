"""Control tables of the supported Dynamixel X-series models, as data.

Register names are an Enum; each model maps the registers it has to (address, size in bytes).
Addresses below 64 are EEPROM (writable only with torque off). Sources: the ROBOTIS e-Manuals
for the XL330-M288-T, XL430-W250-T and XM430-W350-T (firmware 45+).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from difflib import get_close_matches
from enum import Enum

from robot.errors import RigConfigError


class Reg(str, Enum):
    MODEL_NUMBER = "model_number"
    FIRMWARE_VERSION = "firmware_version"
    ID = "id"
    BAUD_RATE = "baud_rate"
    RETURN_DELAY_TIME = "return_delay_time"
    DRIVE_MODE = "drive_mode"
    OPERATING_MODE = "operating_mode"
    HOMING_OFFSET = "homing_offset"
    TEMPERATURE_LIMIT = "temperature_limit"
    MAX_VOLTAGE_LIMIT = "max_voltage_limit"
    MIN_VOLTAGE_LIMIT = "min_voltage_limit"
    CURRENT_LIMIT = "current_limit"
    VELOCITY_LIMIT = "velocity_limit"
    MAX_POSITION_LIMIT = "max_position_limit"
    MIN_POSITION_LIMIT = "min_position_limit"
    SHUTDOWN = "shutdown"
    TORQUE_ENABLE = "torque_enable"
    LED = "led"
    STATUS_RETURN_LEVEL = "status_return_level"
    HARDWARE_ERROR_STATUS = "hardware_error_status"
    BUS_WATCHDOG = "bus_watchdog"
    GOAL_PWM = "goal_pwm"
    GOAL_CURRENT = "goal_current"
    GOAL_VELOCITY = "goal_velocity"
    PROFILE_ACCELERATION = "profile_acceleration"
    PROFILE_VELOCITY = "profile_velocity"
    GOAL_POSITION = "goal_position"
    MOVING = "moving"
    PRESENT_CURRENT = "present_current"   # Present Load (0.1 %) on the XL430, which has no current sensor
    PRESENT_VELOCITY = "present_velocity"
    PRESENT_POSITION = "present_position"
    PRESENT_INPUT_VOLTAGE = "present_input_voltage"
    PRESENT_TEMPERATURE = "present_temperature"


EEPROM_END = 64  # addresses below are EEPROM

_X_SERIES: dict[Reg, tuple[int, int]] = {
    Reg.MODEL_NUMBER: (0, 2),
    Reg.FIRMWARE_VERSION: (6, 1),
    Reg.ID: (7, 1),
    Reg.BAUD_RATE: (8, 1),
    Reg.RETURN_DELAY_TIME: (9, 1),
    Reg.DRIVE_MODE: (10, 1),
    Reg.OPERATING_MODE: (11, 1),
    Reg.HOMING_OFFSET: (20, 4),
    Reg.TEMPERATURE_LIMIT: (31, 1),
    Reg.MAX_VOLTAGE_LIMIT: (32, 2),
    Reg.MIN_VOLTAGE_LIMIT: (34, 2),
    Reg.VELOCITY_LIMIT: (44, 4),
    Reg.MAX_POSITION_LIMIT: (48, 4),
    Reg.MIN_POSITION_LIMIT: (52, 4),
    Reg.SHUTDOWN: (63, 1),
    Reg.TORQUE_ENABLE: (64, 1),
    Reg.LED: (65, 1),
    Reg.STATUS_RETURN_LEVEL: (68, 1),
    Reg.HARDWARE_ERROR_STATUS: (70, 1),
    Reg.BUS_WATCHDOG: (98, 1),
    Reg.GOAL_PWM: (100, 2),
    Reg.GOAL_VELOCITY: (104, 4),
    Reg.PROFILE_ACCELERATION: (108, 4),
    Reg.PROFILE_VELOCITY: (112, 4),
    Reg.GOAL_POSITION: (116, 4),
    Reg.MOVING: (122, 1),
    Reg.PRESENT_CURRENT: (126, 2),
    Reg.PRESENT_VELOCITY: (128, 4),
    Reg.PRESENT_POSITION: (132, 4),
    Reg.PRESENT_INPUT_VOLTAGE: (144, 2),
    Reg.PRESENT_TEMPERATURE: (146, 1),
}
_WITH_CURRENT = {**_X_SERIES, Reg.CURRENT_LIMIT: (38, 2), Reg.GOAL_CURRENT: (102, 2)}

# Bus Watchdog (address 98, RAM): 1..127 arms it in units of 20 ms, 0 disarms it (and clears a
# fired watchdog), 0xFF (-1) is what it reads once it has fired. While it reads 0xFF the servo has
# stopped and its goal registers are read-only (a WRITE of a goal gets a Data Range error, the
# e-Manual's control table for address 98).
BUS_WATCHDOG_UNIT_MS = 20
BUS_WATCHDOG_MAX = 127
BUS_WATCHDOG_FIRED = 0xFF
GOAL_REGS = frozenset({Reg.GOAL_PWM, Reg.GOAL_CURRENT, Reg.GOAL_VELOCITY, Reg.GOAL_POSITION})

# Registers a host may not write (the servo answers an Access error).
READ_ONLY = frozenset({Reg.MODEL_NUMBER, Reg.FIRMWARE_VERSION, Reg.HARDWARE_ERROR_STATUS, Reg.MOVING,
                       Reg.PRESENT_CURRENT, Reg.PRESENT_VELOCITY, Reg.PRESENT_POSITION,
                       Reg.PRESENT_INPUT_VOLTAGE, Reg.PRESENT_TEMPERATURE})

# Baud Rate register value -> bit/s (the same on the three models).
BAUD_RATES: dict[int, int] = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000,
                              6: 4_000_000, 7: 4_500_000}
# The ones a host can drive: dynamixel_sdk's PortHandler has no 4.5 Mbps (getCFlagBaud refuses it,
# and its custom-baud path is a TODO), so a --baud, rig file or scan offers only these.
HOST_BAUD_RATES: tuple[int, ...] = tuple(b for b in BAUD_RATES.values() if b != 4_500_000)

OPERATING_MODES: dict[str, int] = {"current": 0, "velocity": 1, "position": 3, "extended_position": 4,
                                   "current_position": 5, "pwm": 16}

RPM = 2 * math.pi / 60.0


@dataclass(frozen=True)
class ModelSpec:
    name: str
    model_number: int
    table: dict[Reg, tuple[int, int]]
    resolution: int             # ticks per revolution
    current_unit_a: float | None  # A per Present Current unit; None: no current sensor
    velocity_unit: float        # rad/s per Present Velocity / Profile Velocity unit (0.229 rpm)
    accel_unit: float           # rad/s^2 per Profile Acceleration unit (214.577 rev/min^2)
    no_load_speed: float        # rad/s at the nominal voltage
    nominal_voltage: float      # V
    default_temperature_limit: int  # degC
    modes: frozenset[int]       # Operating Mode values the model accepts

    def addr(self, reg: Reg) -> tuple[int, int]:
        try:
            return self.table[reg]
        except KeyError:
            raise KeyError(f"{self.name} has no register {reg.value}") from None

    @property
    def ticks_per_rad(self) -> float:
        return self.resolution / (2 * math.pi)


_VEL = 0.229 * RPM
_ACC = 214.577 * 2 * math.pi / 3600.0
MODELS: dict[str, ModelSpec] = {
    "XL330-M288": ModelSpec("XL330-M288", 1200, _WITH_CURRENT, 4096, 0.001, _VEL, _ACC,
                            no_load_speed=103 * RPM, nominal_voltage=5.0, default_temperature_limit=70,
                            modes=frozenset({0, 1, 3, 4, 5, 16})),
    "XL430-W250": ModelSpec("XL430-W250", 1060, _X_SERIES, 4096, None, _VEL, _ACC,
                            no_load_speed=57 * RPM, nominal_voltage=11.1, default_temperature_limit=72,
                            modes=frozenset({1, 3, 4, 16})),
    "XM430-W350": ModelSpec("XM430-W350", 1020, _WITH_CURRENT, 4096, 0.00269, _VEL, _ACC,
                            no_load_speed=46 * RPM, nominal_voltage=12.0, default_temperature_limit=80,
                            modes=frozenset({0, 1, 3, 4, 5, 16})),
}
MODEL_BY_NUMBER: dict[int, ModelSpec] = {m.model_number: m for m in MODELS.values()}


def model_spec(name: str, where: str = "rig config") -> ModelSpec:
    """The spec of a model by name; an unknown name names the supported ones."""
    try:
        return MODELS[name]
    except KeyError:
        close = get_close_matches(name, MODELS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise RigConfigError(f"{where}: model {name!r} is not supported{hint}; supported: "
                             f"{', '.join(MODELS)}") from None


def model_name(model_number: int) -> str:
    m = MODEL_BY_NUMBER.get(model_number)
    return m.name if m else f"unknown model {model_number}"
