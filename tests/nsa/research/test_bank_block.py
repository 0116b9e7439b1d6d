"""The bank as a feature extractor after ``nsa adapt`` (``nsa.research.bank_block``): per-frame
forward increments sum to the forward log-likelihood, the per-frame performer-normalised
posteriorgram names the action where the best model follows the voice, and the block stacker
learns a useful block, ignores a useless one and is the classifier alone under a strong prior."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hmmlearn.hmm import GaussianHMM

from nsa.classify import log_softmax
from nsa.research.bank_block import (THIRDS, BlockStacking, frame_loglik, posteriorgram,
                                     posteriorgram_block)

ACTS = ["laugh", "cry", "sneeze", "yawn"]


class _Model:
    """The three things ``frame_loglik`` reads of an audio HMM, over hmmlearn's GaussianHMM."""

    def __init__(self, means: np.ndarray, var: float = 1.0) -> None:
        k, d = means.shape
        self.hmm = GaussianHMM(n_components=k, covariance_type="diag", init_params="", params="")
        self.hmm.startprob_ = np.r_[1.0, np.zeros(k - 1)]
        self.hmm.transmat_ = np.eye(k) * 0.9 + np.eye(k, k=1) * 0.1
        self.hmm.transmat_[-1, -1] = 1.0
        self.hmm.means_, self.hmm.covars_ = means, np.full((k, d), var)
        self.startprob_, self.transmat_ = self.hmm.startprob_, self.hmm.transmat_

    def audio_log_frameprob(self, A: np.ndarray) -> np.ndarray:
        return self.hmm._compute_log_likelihood(A)


def test_frame_increments_sum_to_the_forward_loglik(rng) -> None:
    m = _Model(rng.normal(0, 2, (3, 4)))
    A = rng.normal(0, 2, (50, 4))
    inc = frame_loglik(m, A)
    assert inc.shape == (50,)
    assert np.isclose(inc.sum(), m.hmm.score(A))
    assert np.isclose(inc[:10].sum(), m.hmm.score(A[:10]))


ACTION_LEVEL = np.array([-3.0, -1.0, 1.0, 3.0])  # an action's mark on the last feature


def _crossed_bank(rng: np.random.Generator, performers: int = 6) -> SimpleNamespace:
    """Models of (performer, action): two voice features (the performer's voice plus each
    model's own fit to it) and one action feature."""
    entries = {}
    for p in range(performers):
        voice = rng.normal(0, 3.0, 2)
        for a, act in enumerate(ACTS):
            own = voice + rng.normal(0, 0.5, 2)
            means = np.array([[*own, ACTION_LEVEL[a]], [*own, ACTION_LEVEL[a] * 0.8]])
            entries[f"P{p}_{act}"] = SimpleNamespace(person=f"P{p}", action=act, model=_Model(means))
    return SimpleNamespace(entries=entries)


def test_the_posteriorgram_names_the_action_where_the_best_model_follows_the_voice(rng) -> None:
    """A new voice saying an action: the best model overall is often the one whose own fit is
    nearest the voice, whatever its action; the per-frame posteriors with the voice held fixed,
    averaged over performers, name the action more often."""
    bank = _crossed_bank(rng)
    n = 80
    raw = norm = 0
    for _ in range(n):
        a = int(rng.integers(4))
        A = np.column_stack([rng.normal(rng.normal(0, 3.0, 2), 1.0, (60, 2)), rng.normal(ACTION_LEVEL[a], 1.0, 60)])
        scores = {name: frame_loglik(e.model, A).sum() for name, e in bank.entries.items()}
        raw += bank.entries[max(scores, key=scores.__getitem__)].action == ACTS[a]
        pg = posteriorgram(bank, A, ACTS)
        assert pg.shape == (60, 4) and np.all(pg <= 1e-12)  # means of log-posteriors
        norm += int(np.argmax(pg.mean(0))) == a
        block = posteriorgram_block(pg)
        assert block.shape == (4 * (THIRDS + 1),)
        assert np.isclose(block[-4:].sum(), 1.0)
    print(f"[posteriorgram] best model's action {raw / n:.3f}, performer-normalised {norm / n:.3f}")
    assert norm / n >= 0.9
    assert norm / n >= raw / n + 0.1
    with pytest.raises(ValueError, match="every action"):
        posteriorgram(bank, A, [*ACTS, "cough"])


def _experts(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The classifier tells laugh from cry but not sneeze from yawn; a block (6 features, two of
    them telling sneeze from yawn); a block of noise."""
    y = rng.integers(0, 4, n)
    z = rng.normal(0, 1.0, (n, 4))
    z[np.arange(n), y] += np.where(y < 2, 3.0, 0.0)
    z[:, 2:] += np.where(y >= 2, 1.5, 0.0)[:, None]
    F = rng.normal(0, 1.0, (n, 6))
    F[:, 0] += np.where(y == 2, 1.5, 0.0)
    F[:, 1] += np.where(y == 3, 1.5, 0.0)
    return y, log_softmax(z), F * 5.0 + 7.0, rng.normal(0, 1.0, (n, 6))


@pytest.mark.parametrize("n_fit", [40, 200])
def test_block_stacking_learns_a_useful_block_and_ignores_noise(rng, n_fit: int) -> None:
    y, clf, F, noise = _experts(rng, n_fit + 400)
    fit, held = slice(0, n_fit), slice(n_fit, None)
    alone = float(np.mean(clf[held].argmax(1) == y[held]))

    def acc(bs: BlockStacking, B: np.ndarray) -> float:
        return float(np.mean([np.argmax(bs.log_proba(c, f)) == t for c, f, t in zip(clf[held], B[held], y[held])]))

    bs = BlockStacking()
    assert bs.fit(clf[fit], F[fit], y[fit]) is bs
    assert {"alpha_", "W_", "b_", "mean_", "scale_"} <= set(vars(bs)) and bs.W_.shape == (4, 6)
    bn = BlockStacking().fit(clf[fit], noise[fit], y[fit])
    print(f"[block n={n_fit}] classifier {alone:.3f}, with the block {acc(bs, F):.3f}, with noise {acc(bn, noise):.3f}")
    assert acc(bs, F) >= alone + 0.05
    assert acc(bn, noise) >= alone - 0.03
    assert np.abs(bn.W_).max() < np.abs(bs.W_).max()
    stiff = BlockStacking(l2=1e9).fit(clf[fit], F[fit], y[fit])
    for c, f in zip(clf[held][:20], F[held][:20]):
        np.testing.assert_allclose(stiff.log_proba(c, f), log_softmax(c), atol=1e-4)
