"""config/rig.toml and calibration files through the one strict loader (nsa.config): unknown keys
name the file, the key and the closest valid one; types and ranges are checked."""

from __future__ import annotations

import json
import re

import pytest

from nsa.paths import DEFAULT_RIG
from robot.config import load_rig
from robot.dynamixel.calibration import Calibration, ServoCalibration, load_calibration, save_calibration
from robot.errors import RigConfigError

RIG_TEXT = DEFAULT_RIG.read_text()


def _rig(tmp_path, old: str, new: str):
    assert old in RIG_TEXT, old
    path = tmp_path / "rig.toml"
    path.write_text(RIG_TEXT.replace(old, new, 1))
    return path


def test_the_misspelt_watchdog_key_is_refused_naming_watchdog_ms(tmp_path) -> None:
    path = _rig(tmp_path, "watchdog_ms = 250", "watchdog_msec = 50")
    with pytest.raises(RigConfigError) as e:
        load_rig(path)
    msg = str(e.value)
    assert str(path) in msg and "safety.watchdog_msec" in msg and "did you mean 'watchdog_ms'" in msg


@pytest.mark.parametrize("old,new,expect", [
    ("bus_watchdog_ms = 100", "bus_watchdog_ms = 0", r"safety\.bus_watchdog_ms: expected >= 20"),
    ("bus_watchdog_ms = 100", "bus_watchdog_ms = 5000", r"safety\.bus_watchdog_ms: expected <= 2540"),
    ("watchdog_ms = 250", "watchdog_ms = 0", r"safety\.watchdog_ms: expected > 0"),
    ("watchdog_ms = 250", 'watchdog_ms = "250"', r"safety\.watchdog_ms: expected a number"),
    ("min = -0.35", "min = -4.0", r"servo\[0\] 'neck_pitch'\.min: expected >= -3\.14"),
    ('model = "XM430-W350"', 'model = "XM430-W530"', r"servo\[0\] 'neck_pitch'\.model: .*did you mean 'XM430-W350'"),
    ("baudrate = 1000000", "baudrate = 1000001", r"bus\.baudrate: expected one of"),
    ("max_temperature_c = 70.0", "max_temp_c = 70.0", r"safety\.max_temp_c: unknown key; did you mean 'max_temperature_c'"),
    ("[rig]", "[rigg]", r"rigg: unknown key; did you mean 'rig'"),
    ('continue_without = ["corner_l_pull"', 'continue_without = ["corner_l_pul"',
     r"safety\.continue_without: no servo named 'corner_l_pul'; did you mean 'corner_l_pull'"),
    ("direction = 1", "direction = 2", r"servo\[0\] 'neck_pitch'\.direction: expected one of 1, -1"),
    ("id = 1\n", "idd = 1\n", r"servo\[0\] 'neck_pitch'\.idd: unknown key; did you mean 'id'"),
])
def test_bad_rig_values_are_refused_with_file_and_key(tmp_path, old, new, expect) -> None:
    path = _rig(tmp_path, old, new)
    with pytest.raises(RigConfigError, match=expect) as e:
        load_rig(path)
    assert str(e.value).startswith(str(path)) and "\n" not in str(e.value)


def test_the_shipped_rig_loads_with_the_watchdog_and_the_degradable_servos() -> None:
    rig = load_rig()
    assert rig.safety.bus_watchdog_ms == 100 and "jaw" not in rig.safety.continue_without
    assert set(rig.safety.continue_without) < set(rig.servo_names)


def test_calibration_files_are_checked_strictly(tmp_path, rig) -> None:
    path = save_calibration(Calibration({"jaw": ServoCalibration(4, 2100, 1900, 2300)}, baudrate=1_000_000),
                            tmp_path / "rig.calibration.json")
    assert load_calibration(path, rig).servos["jaw"].neutral_tick == 2100
    obj = json.loads(path.read_text())
    for mutate, expect in [
        (lambda o: o["servos"]["jaw"].update(neutral_tik=5), r"servos\.jaw\.neutral_tik: unknown key; did you mean 'neutral_tick'"),
        (lambda o: o["servos"]["jaw"].update(neutral_tick=5000), r"servos\.jaw\.neutral_tick: expected <= 4095"),
        (lambda o: o["servos"]["jaw"].update(neutral_tick=True), r"servos\.jaw\.neutral_tick: expected an integer"),
        (lambda o: o.update(servo=o.pop("servos")), r"servo: unknown key; did you mean 'servos'"),
        (lambda o: o["servos"].update(jaww=o["servos"]["jaw"]), r"servos\.jaww: no such servo .*did you mean 'jaw'"),
        (lambda o: o["servos"]["jaw"].update(id=5), r"servos\.jaw\.id: calibrated as id 5 but the rig has id 4"),
    ]:
        bad = json.loads(json.dumps(obj))
        mutate(bad)
        path.write_text(json.dumps(bad))
        with pytest.raises(RigConfigError, match=expect) as e:
            load_calibration(path, rig)
        assert re.match(re.escape(str(path)), str(e.value))
