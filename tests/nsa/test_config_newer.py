"""A user's config, rig or calibration file with a key this nsa does not know: a typo says
"unknown key" with the valid key it is closest to; a file that says a newer nsa wrote it
(``nsa_version``) says "made by a newer nsa: upgrade nsa, or remove <key>"; any other unknown key
says it is not a key of this nsa, and what to do if the file is a newer nsa's."""

from __future__ import annotations

import json
import re
import string

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa import __version__
from nsa.config import UnknownKeyError, _closest, version_tuple
from nsa.errors import InputError
from nsa.live.config import LIVE_SCHEMA, LiveConfig

MAJOR, MINOR, PATCH = version_tuple(__version__)  # type: ignore[misc]
DETECT = sorted(LIVE_SCHEMA.fields["detect"].fields)  # type: ignore[union-attr]

names = st.text(string.ascii_lowercase + "_", min_size=3, max_size=14).filter(lambda k: k not in DETECT)
newer = st.one_of(
    st.builds(lambda m, p: f"{MAJOR}.{MINOR + m}.{p}", st.integers(1, 50), st.integers(0, 9)),
    st.builds(lambda p: f"{MAJOR}.{MINOR}.{PATCH + p}", st.integers(1, 9)),
    st.builds(lambda a, b: f"{MAJOR + a}.{b}.0", st.integers(1, 3), st.integers(0, 40)))
not_newer = st.one_of(st.just(__version__), st.builds(lambda m: f"{MAJOR}.{max(MINOR - m, 0)}.0", st.integers(1, 29)))


def _load(tmp_path, text: str) -> str:
    path = tmp_path / "live.toml"
    path.write_text(text)
    with pytest.raises(InputError) as e:
        LiveConfig.load(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg, msg  # one line naming the file
    return msg


@settings(max_examples=60, deadline=None)
@given(key=names, version=newer)
def test_a_file_that_says_a_newer_nsa_wrote_it_says_upgrade_or_remove_the_key(tmp_path_factory, key, version) -> None:
    tmp = tmp_path_factory.mktemp("newer")
    msg = _load(tmp, f'nsa_version = "{version}"\n[detect]\n{key} = 3\n')
    assert (f"detect.{key}: made by a newer nsa (nsa_version {version}; this is nsa {__version__}): "
            f"upgrade nsa, or remove detect.{key}") in msg, msg


@settings(max_examples=60, deadline=None)
@given(key=names, version=st.one_of(st.none(), not_newer))
def test_without_a_newer_version_a_key_far_from_every_valid_one_is_not_this_nsas(tmp_path_factory, key,
                                                                                   version) -> None:
    tmp = tmp_path_factory.mktemp("unknown")
    head = "" if version is None else f'nsa_version = "{version}"\n'
    msg = _load(tmp, f"{head}[detect]\n{key} = 3\n")
    close = _closest(key, DETECT)
    assert "made by a newer nsa" not in msg, msg  # the file does not say so
    if close is None:
        assert (f"detect.{key}: unknown key (expected some of {', '.join(DETECT)}): not a key of nsa "
                f"{__version__}; a file for a newer nsa? upgrade nsa, or remove detect.{key}") in msg, msg
    else:  # a typo: the valid key it is closest to, as before
        assert f"detect.{key}: unknown key; did you mean {close!r}?" in msg, msg


@settings(max_examples=40, deadline=None)
@given(key=st.sampled_from(DETECT), cut=st.integers(0, 20))
def test_a_typo_of_a_valid_key_still_names_it(tmp_path_factory, key, cut) -> None:
    typo = key[: cut % len(key)] + key[cut % len(key) + 1:] if len(key) > 4 else key + "s"
    if typo in DETECT:
        return
    msg = _load(tmp_path_factory.mktemp("typo"), f"[detect]\n{typo} = 3\n")
    assert re.search(rf"detect\.{re.escape(typo)}: unknown key; did you mean '", msg), msg


def test_nsa_version_is_read_and_left_out_of_the_config(tmp_path) -> None:
    plain = tmp_path / "plain.toml"
    plain.write_text("[detect]\non_db = 9.0\n")
    stamped = tmp_path / "stamped.toml"
    stamped.write_text(f'nsa_version = "{__version__}"\n[detect]\non_db = 9.0\n')
    a, b = LiveConfig.load(plain), LiveConfig.load(stamped)
    assert a == b and a.detect["on_db"] == 9.0
    # a newer nsa's file with nothing this nsa lacks reads as it is
    stamped.write_text(f'nsa_version = "{MAJOR}.{MINOR + 1}.0"\n[detect]\non_db = 9.0\n')
    assert LiveConfig.load(stamped) == a


@pytest.mark.parametrize("value", ['"banana"', '"0.29"', "29", '"v0.29.0"'])
def test_a_version_that_is_not_one_is_refused_naming_it(tmp_path, value) -> None:
    msg = _load(tmp_path, f"nsa_version = {value}\n")
    assert f"nsa_version: expected a version like {__version__!r}" in msg, msg


def test_the_error_is_an_input_error_with_the_dotted_key(tmp_path) -> None:
    path = tmp_path / "live.toml"
    path.write_text('nsa_version = "9.0.0"\n[detect]\nzzz_level_gate = 1\n')
    with pytest.raises(UnknownKeyError) as e:
        LiveConfig.load(path)
    assert e.value.key == "detect.zzz_level_gate" and e.value.writer == "9.0.0" and e.value.field == e.value.key


def test_a_rig_file_of_a_newer_nsa(tmp_path) -> None:
    from nsa.paths import DEFAULT_RIG
    from robot.config import load_rig
    from robot.errors import RigConfigError

    path = tmp_path / "rig.toml"
    path.write_text('nsa_version = "0.40.1"\n' + DEFAULT_RIG.read_text().replace(
        "watchdog_ms = 250", "watchdog_ms = 250\nbrownout_volts = 10.5", 1))
    with pytest.raises(RigConfigError, match=r"safety\.brownout_volts: made by a newer nsa \(nsa_version 0\.40\.1; "
                                             r".*upgrade nsa, or remove safety\.brownout_volts"):
        load_rig(path)


def test_a_calibration_file_of_a_newer_format_is_a_newer_nsas(tmp_path) -> None:
    from robot.config import load_rig
    from robot.dynamixel.calibration import Calibration, ServoCalibration, load_calibration, save_calibration
    from robot.errors import RigConfigError

    rig = load_rig()
    jaw = rig.servo("jaw")
    path = save_calibration(Calibration({"jaw": ServoCalibration(jaw.id, 2100)}), tmp_path / "c.calibration.json")
    obj = json.loads(path.read_text())
    for fmt, expect in ((2, r"format: made by a newer nsa \(format 2; this nsa reads up to 1\): upgrade nsa"),
                        (0, r"format: expected one of 1, got 0")):
        path.write_text(json.dumps({**obj, "format": fmt}))
        with pytest.raises(RigConfigError, match=expect):
            load_calibration(path, rig)
