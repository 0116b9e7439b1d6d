"""Every cache keyed by the front end rebuilds when the front end changes: a bank, a world-adapted
bank, a classifier or featurised clips made with front end 2's floors (``floors = "absolute"``)
are never served to ``floors = "relative"`` or ``"relative-gated"``, nor any of them to another."""

from __future__ import annotations

import copy
import logging
from pathlib import Path

import pytest

import nsa.hmm.train as train_mod
from nsa.features import MfccConfig
from nsa.hmm.bank_classifier import classifier_path, clips_path
from nsa.hmm.train import default_bank_folder, train_bank
from nsa.hmm.world_bank import world_bank_path

FLOORS = ("absolute", "relative", "relative-gated")


@pytest.fixture(scope="module")
def banks(small_dataset) -> dict[str, object]:
    """The same takes trained with each front end (2 states, 2 EM iterations: only keys are read)."""
    logging.getLogger("nsa").setLevel(logging.WARNING)
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        for floors in FLOORS:
            mp.setattr(train_mod, "features_config", lambda f=floors: MfccConfig(floors=f))
            out[floors] = train_bank(small_dataset, mode="action", n_states=2, seed=0,
                                     params={"n_restarts": 1, "n_iter": 2})
    return out


def test_each_front_end_trains_its_own_bank(banks) -> None:
    assert [banks[f].features.floors for f in FLOORS] == list(FLOORS)


def test_the_default_bank_folder_follows_the_front_end(small_corpus: Path, monkeypatch) -> None:
    folders = set()
    for floors in FLOORS:
        monkeypatch.setattr(train_mod, "features_config", lambda f=floors: MfccConfig(floors=f))
        folders.add(default_bank_folder(small_corpus))
    assert len(folders) == len(FLOORS)


def test_the_world_bank_classifier_and_clips_follow_the_front_end(banks, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    assert len({world_bank_path(banks[f]) for f in FLOORS}) == len(FLOORS)
    assert len({classifier_path(banks[f]) for f in FLOORS}) == len(FLOORS)
    assert len({clips_path("voice-world", "world v4", MfccConfig(floors=f)) for f in FLOORS}) == len(FLOORS)


def test_the_world_bank_key_reads_the_front_end_itself(banks, tmp_path: Path, monkeypatch) -> None:
    """Even a bank whose training frames came out the same under both front ends (a corpus with no
    quiet below either clamp) gets its own world-adapted file: that file computes its features with
    the front end it records."""
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    bank = banks["absolute"]
    relabelled = copy.copy(bank)
    relabelled.features = MfccConfig(floors="relative")
    assert world_bank_path(relabelled) != world_bank_path(bank)
