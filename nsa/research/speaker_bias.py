"""Speaker-adaptive adaptation and scoring with a per-clip cepstral bias (research; issue 9,
docs/results/fusion_synthetic.md): a bias-only CMLLR (constrained MLLR with an identity matrix:
one offset of the cepstra per clip), the simplest transform that separates a speaker's and a
microphone's long-term spectrum from the action.

``nsa.hmm.adapt.speaker_normalised`` moves every clip's mean to one reference, which removes the
action's own mean spectrum along with the voice. Here the offset is estimated against a model,
by maximum likelihood (EM over the model's state posteriors):

    b = argmax_b log p(a_1 - b, ..., a_T - b | model),   b_0 = 0 (the energy column is left)

so the model keeps whatever of the clip its states explain. Adaptation (``bias_adapted_bank``,
speaker-adaptive training's order): each labelled clip's offset is estimated against the best
model of its own action, and the action's models are MAP-adapted to the clip minus it; scoring
(``bias_scores``): every model scores the clip minus that model's own best offset.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

N_ITER = 2


def ml_bias(model: Any, A: np.ndarray, n_iter: int = N_ITER) -> np.ndarray:
    """``(D,)``: the offset ``b`` (``b[0] = 0``) maximising the audio HMM's likelihood of ``A - b``."""
    from nsa.hmm.adapt import state_posteriors

    A = np.asarray(A, dtype=float)
    P = np.linalg.inv(model.audio_covars_)                       # (K, D, D)
    mu = model.audio_means_
    # Start from the clip's mean against the model's training audio: shift-equivariant, so that
    # the EM below (posteriors of ``A - b``) gives the same offset-free clip for any fixed filter.
    b = A.mean(axis=0) - model.train_audio_.mean(axis=0)
    b[0] = 0.0
    for _ in range(n_iter):
        g = state_posteriors(model, A - b)                        # (T, K)
        occ = g.sum(axis=0)
        resid = g.T @ A - occ[:, None] * mu                       # sum_t gamma_tj (a_t - mu_j)
        H = np.einsum("k,kij->ij", occ, P)
        r = np.einsum("kij,kj->i", P, resid)
        b = np.zeros_like(b)
        b[1:] = np.linalg.solve(H[1:, 1:], r[1:])
    return b


def bias_score(model: Any, A: np.ndarray) -> float:
    """The model's forward log-likelihood of ``A`` minus its own best offset (``ml_bias``)."""
    return float(model.score(np.asarray(A, dtype=float) - ml_bias(model, A)))


def bias_scores(bank: Any, A: np.ndarray) -> dict[str, float]:
    """``bias_score`` of ``A`` under every model of ``bank``."""
    return {n: bias_score(e.model, A) for n, e in bank.entries.items()}


def debiased(bank: Any, A: np.ndarray, action: str) -> np.ndarray:
    """``A`` minus its offset against the best (after its offset) of ``action``'s models."""
    fits = [(bias_score(e.model, A), e.model) for e in bank.entries.values() if e.action == action]
    if not fits:
        raise ValueError(f"the bank has no model of {action!r}")
    best = max(fits, key=lambda f: f[0])[1]
    return np.asarray(A, dtype=float) - ml_bias(best, A)


def bias_adapted_bank(bank: Any, clips: Sequence[tuple[np.ndarray, str]]) -> Any:
    """``bank`` MAP-adapted (``nsa.hmm.adapt.adapt_bank_features``) to the labelled ``clips``,
    each first moved by its offset against its own action's best model."""
    from nsa.hmm.adapt import adapt_bank_features

    return adapt_bank_features(bank, [(debiased(bank, A, a), a) for A, a in clips])
