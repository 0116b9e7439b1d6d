"""Fixtures for the live tests: a tiny bank trained on a tiny corpus, a retarget fitted on few
rig poses, the rig, and synthetic laugh-like bursts. Built once per session (a few seconds)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

SR = 48000
FPS = 60


@pytest.fixture(scope="session")
def tiny_corpus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from nsa.corpus import make_corpus

    # Pristine takes: the streams below mix clips into their own noise at known places, and a
    # channel take's own noise bed would start an event before the placed clip's voice does.
    return make_corpus(tmp_path_factory.mktemp("corpus") / "c", performers=2, takes=2, seed=0,
                       channel="none")


@pytest.fixture(scope="session")
def tiny_bank(tiny_corpus: Path):
    from nsa.dataset import Dataset
    from nsa.hmm.train import train_bank

    logging.getLogger("nsa").setLevel(logging.WARNING)
    return train_bank(Dataset.load(tiny_corpus), mode="person-action", n_states=4, seed=0,
                      params={"n_restarts": 1, "n_iter": 10})


@pytest.fixture(scope="session")
def rig():
    from robot.config import load_rig

    return load_rig()


@pytest.fixture(scope="session")
def tiny_retarget(tiny_bank):
    from nsa.live.pipeline import bank_neutral_face
    from sim.rig import FaceRig, fit_retarget

    return fit_retarget(FaceRig.from_xml_path(None, None), n_samples=300, seed=0,
                        source_neutral=bank_neutral_face(tiny_bank))


@pytest.fixture(scope="session")
def corpus_clips(tiny_corpus: Path) -> dict[str, np.ndarray]:
    """One corpus take's audio per action (48 kHz mono)."""
    from nsa.dataset import Dataset

    ds = Dataset.load(tiny_corpus)
    out = {}
    for rec in ds.takes:
        if rec.action not in out:
            out[rec.action] = ds.load_take(rec).audio
    return out


def burst_train(rng: np.random.Generator, n_bursts: int, on_s: float, off_s: float,
                level: float = 0.3) -> np.ndarray:
    """Laugh-like: voiced "ha" bursts (harmonics with a noisy onset) separated by short gaps."""
    out = []
    for _ in range(n_bursts):
        n = int(on_s * SR)
        t = np.arange(n) / SR
        f0 = rng.uniform(180, 260)
        x = sum(np.sin(2 * np.pi * k * f0 * t) / k for k in range(1, 8))
        x = x + 0.3 * rng.standard_normal(n)
        out.append(level * x * np.hanning(n))
        out.append(np.zeros(int(off_s * SR)))
    return np.concatenate(out).astype(np.float32)


@pytest.fixture(scope="session")
def make_bursts():
    return burst_train


@pytest.fixture(scope="session")
def tiny_bank_dir(tiny_bank, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tiny_bank.save(tmp_path_factory.mktemp("bank") / "tiny")


@pytest.fixture(scope="session")
def small_action_bank(tiny_corpus: Path):
    """Four action models with three states: cheap enough to replay all 138 real clips."""
    from nsa.dataset import Dataset
    from nsa.hmm.train import train_bank

    return train_bank(Dataset.load(tiny_corpus), mode="action", n_states=3, seed=0,
                      params={"n_restarts": 1, "n_iter": 10})
