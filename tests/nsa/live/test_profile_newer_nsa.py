"""A speaker profile made by a newer nsa, read by this one (a user who downgraded, a colleague's
file): a detector setting this nsa's detector does not have is refused in one line that says so
and how to go on (upgrade, re-enroll, or --no-profile), by every command that applies a profile's
detector settings, before any work; a setting that is not a number is a damaged profile."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nsa.cli import main
from nsa.errors import ModelFileError
from nsa.features import front_end_record
from nsa.profile import Profile


def _profile(tiny_bank, folder: Path, detect: dict[str, Any]) -> Path:
    from nsa.classify import ActionClassifier

    folder.mkdir(parents=True, exist_ok=True)
    bank = tiny_bank.save(folder / "p.bank.npz")
    rng = np.random.default_rng(0)
    print("[seed] classifier features: 0")
    X = [rng.normal(size=(40, 13)) + 3 * (i % 2) for i in range(8)]
    clf = ActionClassifier(features=tiny_bank.features, calibrate=False, max_false_reject=0.0).fit(
        X, ["laugh", "cry"] * 4)
    return Profile(name="p", classifier=clf, features=front_end_record(tiny_bank.features),
                   bank_file=bank.name, detect=detect).save(folder / "p.npz")


@pytest.fixture(scope="module")
def clip(tiny_bank, tmp_path_factory) -> Path:
    from nsa.io.audio import save_audio

    path = tmp_path_factory.mktemp("clip") / "noise.wav"
    save_audio(path, (0.01 * np.random.default_rng(1).normal(size=tiny_bank.sr)).astype(np.float32), tiny_bank.sr)
    return path


NEWER = {"on_db": 9.0, "off_db": 4.5, "hum_floor_db": 3.0}  # a setting only a newer nsa's detector has


@pytest.mark.parametrize("command", ["replay", "live", "synth", "demo"])
def test_a_newer_nsas_detector_setting_is_refused_in_one_line(command, tiny_bank, clip, tmp_path, capsys) -> None:
    path = _profile(tiny_bank, tmp_path / "prof", NEWER)
    argv = {"replay": ["replay", str(clip), "--backend", "mock", "--fast", "--out", str(tmp_path / "out")],
            "live": ["live", "--input-file", str(clip), "--backend", "mock"],
            "synth": ["synth", str(tmp_path / "prof" / "p.bank.npz"), str(clip), "-o", str(tmp_path / "m.c3d")],
            "demo": ["demo", "--out", str(tmp_path / "demo")]}[command]
    capsys.readouterr()
    assert main([*argv, "--profile", str(path)]) == 1
    err = capsys.readouterr().err.strip()
    print(err)
    assert len(err.splitlines()) == 1 and str(path) in err
    assert "made by a newer nsa (detector setting(s) ['hum_floor_db'] unknown here): upgrade nsa" in err
    assert "nsa enroll" in err and "--no-profile" in err


def test_settings_this_detector_has_are_not_refused(tiny_bank, tmp_path) -> None:
    """Any [detect] setting the detector has (not only the two `nsa enroll` writes) is this nsa's."""
    from nsa.cli import _check_profile_detector

    path = _profile(tiny_bank, tmp_path / "prof", {"on_db": 9.0, "off_db": 4.5, "mute_s": 0.1})
    _check_profile_detector(Profile.load(path))


@pytest.mark.parametrize("detect", [{"on_db": "9", "off_db": 4.5}, {"on_db": float("nan")}, {"on_db": True}])
def test_a_detector_setting_that_is_not_a_number_is_a_damaged_profile(detect, tiny_bank, tmp_path) -> None:
    path = _profile(tiny_bank, tmp_path / "prof", detect)
    with pytest.raises(ModelFileError) as e:
        Profile.load(path)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and str(path) in msg and "malformed detector settings" in msg
    assert "newer" not in msg and "nsa enroll" in msg
    shutil.rmtree(tmp_path / "prof")
