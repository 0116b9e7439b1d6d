"""Fixtures for the synthesis core: a synthetic audio-visual chain with known states, and
models fitted on it once per session (EM is the expensive part)."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.hmm.avhmm import AVHMM

SYNTH_SEED = 20091


class Chain:
    """A 4-state Markov chain; visual = state mean + noise, audio = a linear map of visual + noise."""

    def __init__(self, seed: int = SYNTH_SEED, n_states: int = 4, dv: int = 5, da: int = 6):
        self.rng = np.random.default_rng(seed)
        self.n_states = n_states
        self.means = self.rng.normal(size=(n_states, dv)) * 3.0
        self.W = self.rng.normal(size=(dv, da))

    def take(self, T: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = np.empty(T, dtype=int)
        s[0] = self.rng.integers(self.n_states)
        for t in range(1, T):
            s[t] = s[t - 1] if self.rng.random() < 0.92 else self.rng.integers(self.n_states)
        V = self.means[s] + 0.3 * self.rng.normal(size=(T, self.means.shape[1]))
        A = V @ self.W + 0.3 * self.rng.normal(size=(T, self.W.shape[1]))
        return V, A, s


@pytest.fixture(scope="session")
def chain_data():
    print(f"[seed] synthetic chain: {SYNTH_SEED}")
    chain = Chain()
    train = [chain.take(150) for _ in range(4)]
    test = [chain.take(200) for _ in range(2)]
    return chain, train, test


@pytest.fixture(scope="session")
def chain_model(chain_data) -> AVHMM:
    _, train, _ = chain_data
    return AVHMM(n_states=4, n_restarts=2, random_state=0).fit([t[0] for t in train],
                                                               [t[1] for t in train])


@pytest.fixture(scope="session")
def tiny_preprocessor():
    """A real Preprocessor fitted on random faces of two performers (enough for file round-trips)."""
    from types import SimpleNamespace

    from nsa.prep.pipeline import Preprocessor

    rng = np.random.default_rng(SYNTH_SEED)
    base = rng.normal(size=(30, 3)) * 40.0
    takes = [SimpleNamespace(performer=p, markers=base + off + rng.normal(size=(80, 30, 3)))
             for p, off in (("P01", 0.0), ("P02", 2.0))]
    return Preprocessor(variance=0.95).fit(takes)


@pytest.fixture(scope="session")
def small_corpus(tmp_path_factory):
    """A real (synthetic-performer) corpus on disk: 2 performers x 2 actions x 3 takes."""
    from nsa.corpus import make_corpus

    print("[seed] small corpus: 0")
    # Pristine takes: these tests check the method on audio that carries the face (a channel take
    # at 5 dB SNR may not); tests/nsa/hmm/test_adapt.py brings its own microphone.
    return make_corpus(tmp_path_factory.mktemp("corpus") / "c", performers=2, takes=3, seed=0,
                       actions=("laugh", "sneeze"), workers=1, channel="none")


@pytest.fixture(scope="session")
def small_bank(small_corpus):
    from nsa.dataset import Dataset
    from nsa.hmm.train import train_bank

    return train_bank(Dataset.load(small_corpus), "person-action", n_states=4, seed=0, n_jobs=1,
                      params={"n_restarts": 1, "n_iter": 15})
