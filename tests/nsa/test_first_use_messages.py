"""What a user reads while a first replay builds its defaults (docs/results/first_use.md "Session 33:
C"): each long build says what it builds, for what, that it is once, and the long ones how long.
Before session 33, with the background gate on, its training line said neither that it was once nor
how long, and its clip caches were announced as built "for the default classifier"."""

from __future__ import annotations

import logging
import re

import numpy as np
import pytest

import nsa.hmm.bank_classifier as bc
from nsa.features import MfccConfig


@pytest.fixture(scope="module")
def tiny_bank(small_dataset):
    """A 2-state, 2-iteration bank of the foundation corpus (only its keys are read)."""
    from nsa.hmm.train import train_bank

    return train_bank(small_dataset, mode="action", n_states=2, seed=0, n_jobs=1, params={"n_restarts": 1, "n_iter": 2})


def _said(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "nsa.hmm.bank_classifier"]


def test_the_background_gates_first_build_says_once_and_how_long(tmp_path, monkeypatch, caplog, tiny_bank) -> None:
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    monkeypatch.setattr(bc, "train_background_gate", lambda *a, **k: None)  # what is said before it trains
    with caplog.at_level(logging.INFO, logger="nsa"):
        assert bc.default_background_gate(tiny_bank) is None
    lines = [m for m in _said(caplog) if "background gate" in m]
    assert len(lines) == 1, _said(caplog)
    assert "once" in lines[0] and "cached" in lines[0]
    assert re.search(r"\b\d+ s\b|\bminutes?\b", lines[0]), lines[0]  # how long


def test_each_clip_cache_says_what_it_is_built_for(tmp_path, monkeypatch, caplog) -> None:
    """Every clip cache the product builds (each ``_cached_clips("NAME", ...)`` in nsa/) says which
    model it is for; the background gate's clips are not the classifier's."""
    from pathlib import Path

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    names = {n for f in Path(bc.__file__).parents[1].rglob("*.py")
             for n in re.findall(r'_cached_clips\(\s*"([^"]+)"', f.read_text())}
    assert names == set(bc.CLIPS_FOR)  # every clip cache has its purpose, and no purpose is dead
    said = {}
    for name in sorted(names):
        caplog.clear()
        with caplog.at_level(logging.INFO, logger="nsa"):
            bc._cached_clips(name, "a tag", MfccConfig(), lambda: ([np.zeros((4, 13))], ["x"], ["g"]))
        (line,) = [m for m in _said(caplog) if m.startswith("building ")]
        said[name] = line
        assert "once" in line, line
    for name in ("backgrounds", "background-mixed-targets"):
        assert "for the background gate" in said[name] and "classifier" not in said[name], said[name]
    assert "cough" in said["nontarget"] and "classifier" in said["voice-world"]
