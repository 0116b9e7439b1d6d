"""nsa.config: the one strict loader — unknown keys name the closest valid key, types and ranges
are checked, defaults filled; config/model.toml goes through it."""

from __future__ import annotations

import json
import string
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.config import (MODEL_CONFIG, Field, ListOf, MapOf, Table, check, did_you_mean, load,
                        load_model_config)
from nsa.errors import InputError

SAFETY = Table({
    "safety": Table({
        "watchdog_ms": Field(int, default=250, min=1, max=10_000),
        "safe_state": Field(str, default="torque_off", choices=("torque_off", "neutral", "hold")),
        "fault_policy": MapOf(Field(str, choices=("hold", "neutral", "torque_off")),
                              keys=("comm", "overheating")),
    }),
    "servo": ListOf(Table({"name": Field(str, required=True), "max_speed": Field(float, gt=0.0)}),
                    min_len=1, required=True),
})


def _write(tmp_path: Path, text: str, name: str = "rig.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_typo_names_file_key_and_closest_key(tmp_path: Path) -> None:
    p = _write(tmp_path, '[safety]\nwatchdog_msec = 50\n[[servo]]\nname = "jaw"\n')
    with pytest.raises(InputError) as e:
        load(p, SAFETY)
    msg = str(e.value)
    assert str(p) in msg and "safety.watchdog_msec" in msg and "did you mean 'watchdog_ms'?" in msg
    assert e.value.path == str(p) and e.value.field == "safety.watchdog_msec"


def test_defaults_filled_and_ints_widen_to_float(tmp_path: Path) -> None:
    p = _write(tmp_path, '[[servo]]\nname = "jaw"\nmax_speed = 2\n')
    cfg = load(p, SAFETY)
    assert cfg["safety"] == {"watchdog_ms": 250, "safe_state": "torque_off", "fault_policy": {}}
    assert cfg["servo"] == [{"name": "jaw", "max_speed": 2.0}]
    assert isinstance(cfg["servo"][0]["max_speed"], float)


@pytest.mark.parametrize("text, field, expected", [
    ('[safety]\nwatchdog_ms = 0\n', "safety.watchdog_ms", ">= 1"),
    ('[safety]\nwatchdog_ms = 2.5\n', "safety.watchdog_ms", "an integer"),
    ('[safety]\nwatchdog_ms = true\n', "safety.watchdog_ms", "an integer"),
    ('[safety]\nsafe_state = "torque_of"\n', "safety.safe_state", "did you mean 'torque_off'"),
    ('[safety]\nfault_policy = { com = "hold" }\n', "safety.fault_policy.com", "did you mean 'comm'"),
    ('[safety]\nfault_policy = { comm = "off" }\n', "safety.fault_policy.comm", "expected one of"),
    ('[[servo]]\nname = "a"\nmax_speed = 0.0\n', "servo[0].max_speed", "> 0.0"),
    ('[[servo]]\nmax_speed = 1.0\n', "servo[0].name", "missing key"),
    ('safety = 3\n', "safety", "expected a table"),
])
def test_bad_values_are_one_line_errors(tmp_path: Path, text: str, field: str, expected: str) -> None:
    if "[[servo]]" not in text:
        text += '[[servo]]\nname = "jaw"\n'
    with pytest.raises(InputError) as e:
        load(_write(tmp_path, text), SAFETY)
    assert e.value.field == field and expected in str(e.value) and "\n" not in str(e.value)


def test_missing_required_array_and_empty_array(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="servo: missing key"):
        load(_write(tmp_path, "[safety]\n"), SAFETY)
    with pytest.raises(InputError, match="at least 1 items"):
        load(_write(tmp_path, "servo = []\n"), SAFETY)


def test_json_files_and_parse_errors(tmp_path: Path) -> None:
    p = _write(tmp_path, json.dumps({"servo": [{"name": "jaw", "max_speed": None}]}), "cal.json")
    with pytest.raises(InputError, match=r"servo\[0\]\.max_speed: expected a number, got null"):
        load(p, SAFETY)
    ok = Table({"offset": Field(float, nullable=True)})
    assert load(_write(tmp_path, '{"offset": null}', "o.json"), ok) == {"offset": None}
    with pytest.raises(InputError, match="not valid JSON"):
        load(_write(tmp_path, "{", "bad.json"), ok)
    with pytest.raises(InputError, match="not valid TOML"):
        load(_write(tmp_path, "[x", "bad.toml"), ok)
    with pytest.raises(InputError, match="file not found"):
        load(tmp_path / "absent.toml", ok)
    with pytest.raises(InputError, match="top"):
        load(_write(tmp_path, "[1, 2]", "list.json"), ok)


def test_model_config_reads_and_rejects_a_typo(tmp_path: Path) -> None:
    cfg = load_model_config()
    assert cfg["synth"]["plus"]["context"] == 8 and cfg["bank"]["plus_top_n"] == 3
    bad = MODEL_CONFIG.read_text().replace("n_restarts = 3", "n_restart = 3")
    with pytest.raises(InputError) as e:
        load_model_config(_write(tmp_path, bad, "model.toml"))
    assert e.value.field == "hmm.n_restart" and "did you mean 'n_restarts'" in str(e.value)
    no_plus = MODEL_CONFIG.read_text().split("[synth.plus]")[0]
    with pytest.raises(InputError, match=r"synth\.plus: missing table"):
        load_model_config(_write(tmp_path, no_plus, "model.toml"))


KEYS = ("watchdog_ms", "safe_state", "fault_policy")
names = st.text(string.ascii_lowercase + "_", min_size=1, max_size=14)


@settings(max_examples=200, deadline=None)
@given(key=names)
def test_any_unknown_key_is_refused_with_its_name(key: str) -> None:
    spec = SAFETY.fields["safety"]
    if key in KEYS:
        check({key: spec.fields[key].default if key != "fault_policy" else {}}, spec)
        return
    with pytest.raises(InputError) as e:
        check({key: 1}, spec, where="safety", path="rig.toml")
    assert e.value.field == f"safety.{key}" and e.value.path == "rig.toml"
    assert did_you_mean(key, KEYS) in str(e.value)


@settings(max_examples=200, deadline=None)
@given(v=st.one_of(st.integers(-10**6, 10**6), st.floats(allow_nan=True), st.booleans(),
                   st.text(max_size=5), st.none()))
def test_range_check_accepts_exactly_the_declared_space(v) -> None:
    spec = Field(float, min=-1.0, max=2.0)
    inside = (isinstance(v, (int, float)) and not isinstance(v, bool) and v == v and -1.0 <= v <= 2.0)
    if inside:
        assert check(v, spec) == float(v)
    else:
        with pytest.raises(InputError):
            check(v, spec)


def test_dataclass_table_follows_the_class(tmp_path: Path) -> None:
    from dataclasses import dataclass

    from nsa.config import dataclass_table

    @dataclass(frozen=True)
    class Opts:
        lag: int = 8
        gain: float | None = None
        method: str = "avhmm+"

    spec = dataclass_table(Opts, {"lag": Field(int, min=0)})
    assert check({"gain": 2, "method": "x"}, spec) == {"gain": 2.0, "method": "x"}
    with pytest.raises(InputError, match="did you mean 'lag'"):
        check({"lga": 3}, spec)
    with pytest.raises(InputError, match=">= 0"):
        check({"lag": -1}, spec)
    with pytest.raises(TypeError, match="does not have"):
        dataclass_table(Opts, {"nope": Field(int)})
    bad = MODEL_CONFIG.read_text().replace("numcep =", "numcepp =")
    with pytest.raises(InputError, match=r"features\.numcepp: unknown key; did you mean 'numcep'"):
        load_model_config(_write(tmp_path, bad, "model.toml"))
