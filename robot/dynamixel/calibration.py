"""Calibration files: per servo, the tick read at the joint's neutral pose and, when measured,
at its two limits. Written atomically next to the rig file as ``<rig>.calibration.json``."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from nsa.io.atomic import write_text
from robot.config import RigConfig
from robot.errors import RigConfigError

FORMAT = 1


@dataclass(frozen=True)
class ServoCalibration:
    id: int
    neutral_tick: int
    min_tick: int | None = None   # measured at the joint's min (None: not measured)
    max_tick: int | None = None


@dataclass(frozen=True)
class Calibration:
    servos: dict[str, ServoCalibration]
    baudrate: int | None = None
    recorded: str | None = None
    path: Path | None = None


def calibration_path(rig: RigConfig) -> Path:
    """``config/rig.toml`` -> ``config/rig.calibration.json``."""
    if rig.path is None:
        raise RigConfigError("the rig was not loaded from a file, so it has no calibration file beside it")
    return rig.path.with_name(rig.path.stem + ".calibration.json")


def save_calibration(cal: Calibration, path: str | Path) -> Path:
    path = Path(path)
    obj = {"format": FORMAT, "baudrate": cal.baudrate,
           "recorded": cal.recorded or time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "servos": {n: asdict(s) for n, s in cal.servos.items()}}
    write_text(path, json.dumps(obj, indent=2) + "\n")
    return path


def load_calibration(path: str | Path, rig: RigConfig) -> Calibration:
    """Read and validate a calibration file against the rig; errors name the file and field."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except FileNotFoundError:
        raise RigConfigError(f"{path}: calibration file not found (make one with: nsa servo calibrate)") from None
    except json.JSONDecodeError as e:
        raise RigConfigError(f"{path}: not valid JSON ({e})") from e
    if not isinstance(obj, dict) or obj.get("format") != FORMAT:
        raise RigConfigError(f"{path}: format: expected {FORMAT}, got {obj.get('format') if isinstance(obj, dict) else obj!r}")
    servos_raw = obj.get("servos")
    if not isinstance(servos_raw, dict):
        raise RigConfigError(f"{path}: servos: expected a table of servo name -> calibration")
    servos: dict[str, ServoCalibration] = {}
    for name, t in servos_raw.items():
        where = f"{path}: servos.{name}"
        if name not in rig.servo_names:
            raise RigConfigError(f"{where}: no such servo in {rig.path or 'the rig'}")
        if not isinstance(t, dict):
            raise RigConfigError(f"{where}: expected a table")
        vals = {}
        for key in ("id", "neutral_tick", "min_tick", "max_tick"):
            v = t.get(key)
            if v is None and key in ("min_tick", "max_tick"):
                vals[key] = None
                continue
            if isinstance(v, bool) or not isinstance(v, int):
                raise RigConfigError(f"{where}.{key}: expected an integer, got {v!r}")
            vals[key] = v
        if vals["id"] != rig.servo(name).id:
            raise RigConfigError(f"{where}.id: calibrated as id {vals['id']} but the rig has id {rig.servo(name).id}")
        servos[name] = ServoCalibration(**vals)
    return Calibration(servos, baudrate=obj.get("baudrate"), recorded=obj.get("recorded"), path=path)
