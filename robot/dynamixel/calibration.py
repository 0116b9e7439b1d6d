"""Calibration files: per servo, the tick read at the joint's neutral pose and, when measured,
at its two limits. Written atomically as ``<rig>.calibration.json`` beside the user's rig file,
or in the user config folder for the shipped ``config/rig.toml`` (:func:`calibration_path`)."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from nsa.config import Field, MapOf, Table, check, did_you_mean, read_document
from nsa.errors import InputError
from nsa.io.atomic import write_text
from nsa.paths import CONFIG_DIR, user_config_dir
from robot.config import RigConfig
from robot.dynamixel.tables import BAUD_RATES, MODELS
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
    """Where a rig's calibration lives: beside the user's own rig file
    (``my_head.toml`` -> ``my_head.calibration.json``), or in the user config folder for the
    rig shipped in the project's ``config/`` (never written into the source tree)."""
    if rig.path is None:
        raise RigConfigError("the rig was not loaded from a file, so it has no calibration file beside it")
    name = rig.path.stem + ".calibration.json"
    if rig.path.resolve().parent == CONFIG_DIR.resolve():
        return user_config_dir() / name
    return rig.path.with_name(name)


def save_calibration(cal: Calibration, path: str | Path) -> Path:
    path = Path(path)
    obj = {"format": FORMAT, "baudrate": cal.baudrate,
           "recorded": cal.recorded or time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "servos": {n: asdict(s) for n, s in cal.servos.items()}}
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, json.dumps(obj, indent=2) + "\n")
    return path


def calibration_schema() -> Table:
    """A calibration file as the strict loader (nsa.config) checks it."""
    top = max(m.resolution for m in MODELS.values()) - 1
    return Table({
        "format": Field(int, required=True, choices=(FORMAT,), newer_above=FORMAT),  # 2: a newer nsa's
        "baudrate": Field(int, nullable=True, choices=tuple(BAUD_RATES.values())),
        "recorded": Field(str, nullable=True),
        "servos": MapOf(Table({"id": Field(int, required=True, min=0, max=252),
                               "neutral_tick": Field(int, required=True, min=0, max=top),
                               "min_tick": Field(int, nullable=True, min=0, max=top),
                               "max_tick": Field(int, nullable=True, min=0, max=top)}), required=True),
    })


def load_calibration(path: str | Path, rig: RigConfig) -> Calibration:
    """Read and validate a calibration file against the rig; errors name the file and field."""
    path = Path(path)
    try:
        obj = check(read_document(path), calibration_schema(), path=path)
    except InputError as e:
        hint = " (make one with: nsa servo calibrate)" if not path.exists() else ""
        raise RigConfigError(f"{e}{hint}") from e
    servos: dict[str, ServoCalibration] = {}
    for name, t in obj["servos"].items():
        where = f"{path}: servos.{name}"
        if name not in rig.servo_names:
            raise RigConfigError(f"{where}: no such servo in {rig.path or 'the rig'}"
                                 f"{did_you_mean(name, rig.servo_names)}")
        if t["id"] != rig.servo(name).id:
            raise RigConfigError(f"{where}.id: calibrated as id {t['id']} but the rig has id {rig.servo(name).id}")
        servos[name] = ServoCalibration(**t)
    return Calibration(servos, baudrate=obj.get("baudrate"), recorded=obj.get("recorded"), path=path)
