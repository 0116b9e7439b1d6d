"""Load config/rig.toml: the servos, the bus, the safety policy and cross-joint constraints.

The simulation and the Dynamixel backend read the same file through this module.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nsa.config import Field, ListOf, MapOf, Table, check, did_you_mean, read_document
from nsa.errors import InputError
from nsa.paths import DEFAULT_RIG
from robot.errors import RigConfigError

FAULT_ACTIONS = ("hold", "neutral", "torque_off")
# How often the backend reads every servo's Bus Watchdog (address 98) when [bus].state_rate_hz
# has no "watchdog": a servo stopped by it while the host saw no silence of its own (its packets
# came late) is found within this period (docs/robot.md "The servos' own backstop").
WATCHDOG_CHECK_HZ = 4.0


@dataclass(frozen=True)
class ServoConfig:
    name: str
    id: int
    model: str
    joint: str
    min: float
    max: float
    neutral: float
    direction: int
    max_speed: float  # rad/s of joint angle
    max_accel: float  # rad/s^2


@dataclass(frozen=True)
class Constraint:
    """sum(terms[name] * angle[name]) >= min."""
    name: str
    terms: dict[str, float]
    min: float


@dataclass(frozen=True)
class BusConfig:
    port: str = "/dev/ttyUSB0"
    baudrate: int = 1_000_000
    protocol: float = 2.0
    return_delay_us: int = 0
    operating_mode: str = "position"
    # reads per second of each register block: "position" (present current..position),
    # "temperature" (input voltage, temperature), "watchdog" (the Bus Watchdog, address 98)
    state_rate_hz: dict[str, float] = field(default_factory=lambda: {"position": 20.0, "temperature": 1.0})


@dataclass(frozen=True)
class SafetyConfig:
    watchdog_ms: float = 250.0       # the gate's: no new target for this long -> fault_policy.watchdog
    safe_state: str = "torque_off"
    fault_policy: dict[str, str] = field(default_factory=dict)
    max_temperature_c: float = 70.0
    bus_watchdog_ms: float = 100.0   # the servos' own (Bus Watchdog): no packet for this long -> they stop
    continue_without: tuple[str, ...] = ()  # servos whose loss the show survives (degraded)


@dataclass(frozen=True)
class RigConfig:
    name: str
    frame_rate: float
    servos: tuple[ServoConfig, ...]
    bus: BusConfig
    safety: SafetyConfig
    constraints: tuple[Constraint, ...]
    path: Path | None = None

    @property
    def servo_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.servos)

    def servo(self, name: str) -> ServoConfig:
        for s in self.servos:
            if s.name == name:
                return s
        raise KeyError(f"no servo named {name!r} in {self.path or 'rig config'}; "
                       f"servos are {', '.join(self.servo_names)}")


_NUM = (int, float)
_KINDS = ("comm", "overheating", "overload", "input_voltage", "electrical_shock", "encoder", "hardware",
          "watchdog", "instruction", "setup", "nonfinite")


def _servo_table() -> Table:
    from robot.dynamixel.tables import MODELS

    # a joint limit must stay inside one turn of the horn about its centre (position mode)
    def angle() -> Field:
        return Field(float, required=True, min=-math.pi, max=math.pi)
    return Table({
        "name": Field(str, required=True), "id": Field(int, required=True, min=0, max=252),
        "model": Field(str, required=True, choices=tuple(MODELS)), "joint": Field(str, required=True),
        "min": angle(), "max": angle(), "neutral": angle(), "direction": Field(int, required=True, choices=(1, -1)),
        "max_speed": Field(float, required=True, gt=0.0, max=50.0),
        "max_accel": Field(float, required=True, gt=0.0, max=10_000.0),
    })


def rig_schema() -> Table:
    """config/rig.toml as the strict loader (nsa.config) checks it: every key, type and range."""
    from robot.dynamixel.tables import BUS_WATCHDOG_MAX, BUS_WATCHDOG_UNIT_MS, HOST_BAUD_RATES, OPERATING_MODES

    return Table({
        "rig": Table({"name": Field(str), "frame_rate": Field(float, gt=0.0, max=1000.0)}),
        "bus": Table({
            "port": Field(str), "baudrate": Field(int, choices=HOST_BAUD_RATES),
            "protocol": Field(float, choices=(2.0,)), "return_delay_us": Field(int, min=0, max=508),
            "operating_mode": Field(str, choices=tuple(OPERATING_MODES)),
            "state_rate_hz": MapOf(Field(float, gt=0.0, max=1000.0), keys=("position", "temperature", "watchdog")),
        }),
        "safety": Table({
            "watchdog_ms": Field(float, gt=0.0, max=60_000.0),
            "safe_state": Field(str, choices=FAULT_ACTIONS),
            "fault_policy": MapOf(Field(str, choices=FAULT_ACTIONS), keys=_KINDS),
            "max_temperature_c": Field(float, gt=0.0, max=100.0),
            "bus_watchdog_ms": Field(float, min=BUS_WATCHDOG_UNIT_MS, max=BUS_WATCHDOG_MAX * BUS_WATCHDOG_UNIT_MS),
            "continue_without": ListOf(Field(str)),
        }),
        "constraint": ListOf(Table({"name": Field(str, required=True),
                                    "terms": MapOf(Field(float), required=True),
                                    "min": Field(float, required=True)})),
        "servo": ListOf(_servo_table(), min_len=1, required=True),
    })


def _servo_named(message: str, data: dict[str, Any]) -> str:
    """``servo[3].max_sped: ...`` -> ``servo[3] 'jaw'.max_sped: ...``: with 18 [[servo]] tables a
    builder should not have to count to the one meant."""
    def name(m: re.Match[str]) -> str:
        servos = data.get("servo")
        i = int(m.group(1))
        t = servos[i] if isinstance(servos, list) and i < len(servos) else None
        return f"{m.group(0)} {t['name']!r}" if isinstance(t, dict) and isinstance(t.get("name"), str) else m.group(0)

    return re.sub(r"\bservo\[(\d+)\]", name, message, count=1)


def parse_rig(data: dict[str, Any], source: str = "rig config") -> RigConfig:
    """Validate a parsed rig TOML (unknown keys, types and ranges by the strict loader, then
    what involves several keys); every error names the file, the servo and the field."""
    try:
        doc = check(data, rig_schema(), path=source)
    except InputError as e:
        raise RigConfigError(_servo_named(str(e), data)) from e
    servos: list[ServoConfig] = []
    seen_ids: set[int] = set()
    for i, t in enumerate(doc["servo"]):
        s = ServoConfig(**t)
        where = f"{source}: servo {s.name!r}"
        if s.name in {x.name for x in servos}:
            raise RigConfigError(f"{where}: duplicate servo name")
        if s.id in seen_ids:
            raise RigConfigError(f"{where}.id: id {s.id} is used by another servo")
        if not s.min < s.max:
            raise RigConfigError(f"{where}: expected min < max, got min={s.min} max={s.max}")
        if not s.min <= s.neutral <= s.max:
            raise RigConfigError(f"{where}.neutral: {s.neutral} is outside [{s.min}, {s.max}]")
        seen_ids.add(s.id)
        servos.append(s)
    names = [s.name for s in servos]
    bus = BusConfig(**doc["bus"])
    saf = doc["safety"]
    for n in saf.get("continue_without", []):
        if n not in names:
            raise RigConfigError(f"{source}: safety.continue_without: no servo named {n!r}{did_you_mean(n, names)}")
    safety = SafetyConfig(**{**saf, "continue_without": tuple(saf.get("continue_without", ()))})
    constraints = []
    for i, c in enumerate(doc.get("constraint", [])):
        for n in c["terms"]:
            if n not in names:
                raise RigConfigError(f"{source}: constraint[{i}].terms: unknown servo {n!r}{did_you_mean(n, names)}")
        constraints.append(Constraint(name=c["name"], terms=dict(c["terms"]), min=c["min"]))
    rig = doc["rig"]
    return RigConfig(
        name=str(rig.get("name", "rig")),
        frame_rate=float(rig.get("frame_rate", 60.0)),
        servos=tuple(servos),
        bus=bus,
        safety=safety,
        constraints=tuple(constraints),
    )


def load_rig(path: str | Path | None = None) -> RigConfig:
    """Read and validate a rig file (default: the project's config/rig.toml)."""
    if path is None:
        path = DEFAULT_RIG
    path = Path(path)
    if not path.is_file():
        raise RigConfigError(f"{path}: rig file not found")
    try:
        data = read_document(path)
    except InputError as e:
        raise RigConfigError(str(e)) from e
    cfg = parse_rig(data, source=str(path))
    return RigConfig(**{**cfg.__dict__, "path": path})
