"""The pooled per-action HMMs (``nsa.research.action_expert``): MAP toward the bank's model, and an
expert that hears an action's timing where clip statistics cannot."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hmmlearn.hmm import GaussianHMM

from nsa.research.action_expert import ActionExpert, best_prior, pooled_hmm

D = 3


class _AudioSide:
    """The audio side of an ``AVHMM`` as the expert reads it (start, transitions, full-covariance
    Gaussians, ``check_audio``, ``score``), on an hmmlearn model."""

    def __init__(self, means: np.ndarray, trans: np.ndarray, var: float = 1.0) -> None:
        K = len(means)
        self.startprob_ = np.r_[1.0, np.zeros(K - 1)]
        self.transmat_ = trans
        self.audio_means_ = np.asarray(means, dtype=float)
        self.audio_covars_ = np.tile(var * np.eye(D), (K, 1, 1))
        self._hmm = GaussianHMM(K, covariance_type="full", init_params="", params="")
        self._hmm.n_features = D
        self._hmm.startprob_, self._hmm.transmat_ = self.startprob_, trans
        self._hmm.means_, self._hmm.covars_ = self.audio_means_, self.audio_covars_

    def check_audio(self, A: np.ndarray) -> np.ndarray:
        A = np.asarray(A, dtype=float)
        if A.ndim != 2 or A.shape[1] != D:
            raise ValueError(f"expected (frames, {D}), got {A.shape}")
        return A

    def score(self, A: np.ndarray) -> float:
        return float(self._hmm.score(A))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        return self._hmm.sample(n, random_state=int(rng.integers(2**31)))[0]


def _left_right(K: int, stay: float) -> np.ndarray:
    T = np.eye(K) * stay + np.eye(K, k=1) * (1 - stay)
    T[-1, -1] = 1.0
    return T


LOW, HIGH = np.zeros(D), np.full(D, 3.0)


def test_the_prior_weighs_tau_frames_per_state(rng) -> None:
    """Clips from a model whose means sit 2 above the prior's: with tau near 0 the pooled means
    are the clips' (ML), with a huge tau the prior's, and with tau equal to a state's frames about
    half way: few clips move the model a little, many a lot."""
    prior = _AudioSide(np.array([LOW, HIGH]), _left_right(2, 0.95))
    truth = _AudioSide(np.array([LOW + 2.0, HIGH + 2.0]), _left_right(2, 0.95))
    clips = [truth.sample(80, rng) for _ in range(10)]
    ml = pooled_hmm(prior, clips, relevance=1e-6)
    assert np.abs(ml.means_ - truth.audio_means_).max() < 0.3
    stiff = pooled_hmm(prior, clips, relevance=1e7)
    assert np.abs(stiff.means_ - prior.audio_means_).max() < 0.01
    moved = []
    for tau in (40.0, 400.0):  # between: each state's mean is Gauvain-Lee's, at the fitted posteriors
        mid = pooled_hmm(prior, clips, relevance=tau)
        X = np.concatenate(clips)
        g = mid.predict_proba(X, [len(A) for A in clips])
        want = (tau * prior.audio_means_ + g.T @ X) / (tau + g.sum(0))[:, None]
        assert np.abs(mid.means_ - want).max() < 0.05
        moved.append(float(np.abs(mid.means_ - prior.audio_means_).mean()))
    assert moved[0] > moved[1] + 0.2, moved  # more prior frames, less movement


def test_the_expert_hears_the_order_that_clip_statistics_miss(rng) -> None:
    """Two actions with the same two sounds in opposite order (rising / falling): every clip's
    mean and spread are alike, so only the timing tells them apart. The bank's models of each
    action are a little off (wrong means, wrong durations); the pooled experts adapted to a few
    clips of each pick the action of new clips; the clips' mean alone is at chance."""
    rise = _AudioSide(np.array([LOW, HIGH]), _left_right(2, 0.95))
    fall = _AudioSide(np.array([HIGH, LOW]), _left_right(2, 0.95))
    off = lambda m, d: _AudioSide(m + d, _left_right(2, 0.8), var=2.0)  # noqa: E731
    bank = SimpleNamespace(entries={
        f"P{p}_{a}": SimpleNamespace(action=a, model=off(src.audio_means_, rng.normal(0, 0.5, (2, D))))
        for p in range(3) for a, src in (("rise", rise), ("fall", fall))})

    def clip(action: str) -> np.ndarray:  # the two sounds, each 20-40 frames, in the action's order
        first, second = (LOW, HIGH) if action == "rise" else (HIGH, LOW)
        n1, n2 = rng.integers(20, 41, 2)
        return np.r_[first + rng.normal(0, 1, (n1, D)), second + rng.normal(0, 1, (n2, D))]

    train = [(clip(a), a) for a in ("rise", "fall") for _ in range(4)]
    ex = ActionExpert().fit(bank, train)
    assert set(ex.models_) == {"rise", "fall"}
    test = [(clip(a), a) for a in ("rise", "fall") for _ in range(30)]
    right = np.mean([max(s := ex.scores(A), key=s.__getitem__) == a for A, a in test])
    means = np.array([A.mean() for A, _ in test])
    assert right >= 0.95, right
    assert abs(means[:30].mean() - means[30:].mean()) < 0.3  # the clips' statistics do not separate them


def test_best_prior_is_the_model_that_fits_the_pooled_clips(rng) -> None:
    near = _AudioSide(np.array([LOW, HIGH]), _left_right(2, 0.9))
    far = _AudioSide(np.array([LOW - 4, HIGH + 4]), _left_right(2, 0.9))
    clips = [near.sample(50, rng) for _ in range(3)]
    assert best_prior([far, near], clips) is near


def test_bad_inputs_are_refused(rng) -> None:
    m = _AudioSide(np.array([LOW, HIGH]), _left_right(2, 0.9))
    with pytest.raises(ValueError, match="relevance"):
        pooled_hmm(m, [m.sample(20, rng)], relevance=0.0)
    with pytest.raises(ValueError, match="no clips"):
        pooled_hmm(m, [])
    bank = SimpleNamespace(entries={"P1_rise": SimpleNamespace(action="rise", model=m)})
    with pytest.raises(ValueError, match="no model of 'fall'"):
        ActionExpert().fit(bank, [(m.sample(20, rng), "fall")])
