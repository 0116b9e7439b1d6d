"""Load config/rig.toml: the servos, the bus, the safety policy and cross-joint constraints.

The simulation and the Dynamixel backend read the same file through this module.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robot.errors import RigConfigError

FAULT_ACTIONS = ("hold", "neutral", "torque_off")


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


def _req(table: dict[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in table:
        raise RigConfigError(f"{where}: missing field {key!r}")
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, kind):
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise RigConfigError(f"{where}.{key}: expected {names}, got {value!r}")
    return value


def parse_rig(data: dict[str, Any], source: str = "rig config") -> RigConfig:
    """Validate a parsed rig TOML; every error names the file, the servo and the field."""
    rig = data.get("rig", {})
    servos_raw = data.get("servo")
    if not servos_raw:
        raise RigConfigError(f"{source}: no [[servo]] tables")
    servos = []
    seen_names: set[str] = set()
    seen_ids: set[int] = set()
    num = (int, float)
    for i, t in enumerate(servos_raw):
        where = f"{source}: servo[{i}]"
        name = _req(t, "name", str, where)
        where = f"{source}: servo {name!r}"
        s = ServoConfig(
            name=name,
            id=_req(t, "id", int, where),
            model=_req(t, "model", str, where),
            joint=_req(t, "joint", str, where),
            min=float(_req(t, "min", num, where)),
            max=float(_req(t, "max", num, where)),
            neutral=float(_req(t, "neutral", num, where)),
            direction=_req(t, "direction", int, where),
            max_speed=float(_req(t, "max_speed", num, where)),
            max_accel=float(_req(t, "max_accel", num, where)),
        )
        if name in seen_names:
            raise RigConfigError(f"{where}: duplicate servo name")
        if s.id in seen_ids:
            raise RigConfigError(f"{where}.id: id {s.id} is used by another servo")
        if not 0 <= s.id <= 252:
            raise RigConfigError(f"{where}.id: expected 0..252, got {s.id}")
        if not s.min < s.max:
            raise RigConfigError(f"{where}: expected min < max, got min={s.min} max={s.max}")
        if not s.min <= s.neutral <= s.max:
            raise RigConfigError(f"{where}.neutral: {s.neutral} is outside [{s.min}, {s.max}]")
        if s.direction not in (1, -1):
            raise RigConfigError(f"{where}.direction: expected 1 or -1, got {s.direction}")
        if s.max_speed <= 0 or s.max_accel <= 0:
            raise RigConfigError(f"{where}: max_speed and max_accel must be > 0")
        seen_names.add(name)
        seen_ids.add(s.id)
        servos.append(s)

    bus_t = data.get("bus", {})
    bus = BusConfig(**{k: v for k, v in bus_t.items() if k in BusConfig.__dataclass_fields__})
    saf_t = data.get("safety", {})
    safety = SafetyConfig(**{k: tuple(v) if k == "continue_without" else v for k, v in saf_t.items()
                             if k in SafetyConfig.__dataclass_fields__})
    for kind, action in list(safety.fault_policy.items()) + [("safe_state", safety.safe_state)]:
        if action not in FAULT_ACTIONS:
            raise RigConfigError(f"{source}: safety.{kind}: expected one of {FAULT_ACTIONS}, got {action!r}")

    constraints = []
    for i, c in enumerate(data.get("constraint", [])):
        where = f"{source}: constraint[{i}]"
        terms = _req(c, "terms", dict, where)
        for n in terms:
            if n not in seen_names:
                raise RigConfigError(f"{where}.terms: unknown servo {n!r}")
        constraints.append(Constraint(name=_req(c, "name", str, where),
                                      terms={k: float(v) for k, v in terms.items()},
                                      min=float(_req(c, "min", num, where))))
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
        path = Path(__file__).resolve().parents[1] / "config" / "rig.toml"
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise RigConfigError(f"{path}: rig file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise RigConfigError(f"{path}: not valid TOML ({e})") from e
    cfg = parse_rig(data, source=str(path))
    return RigConfig(**{**cfg.__dict__, "path": path})
