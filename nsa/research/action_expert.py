"""The adapted bank as an action expert: one pooled audio HMM per action (research; issue 9,
"fused with the classifier >= classifier alone + 3 points"; docs/results/adapted_fusion.md).

``nsa adapt`` MAP-adapts each of the bank's performer x action models to the clips of its action.
In ``../shared/data/nonverbal`` 42 of 45 speakers say one action only, so an action's models learn
those speakers' voices, and the bank's choice (the best model, or the performer-normalised
posterior) then asks which voice a clip is. What the clips can teach is the action pooled over
their speakers. ``ActionExpert`` keeps ONE audio HMM per action, re-estimated by EM on all that
action's adaptation clips (start, transitions, means, covariances: the action's timing is what
an HMM has and a classifier's clip statistics lack), with the bank's model of that action that
fits the pooled clips best as the MAP prior (Gauvain & Lee 1994's conjugate priors, in hmmlearn's
form): with ``tau`` frames of prior weight per state

    mu = (tau mu0 + sum g a) / (tau + N),
    Sigma = (tau Sigma0 + tau (mu - mu0)(mu - mu0)' + sum g (a - mu)(a - mu)') / (tau + N),
    A_ij ~ tau A0_ij + sum xi_ij,

so a state or transition the clips barely visit keeps the bank's parameters, and a few clips
still give a usable model. A clip's score under each action is its per-frame log-likelihood.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from nsa.hmm.adapt import RELEVANCE

N_ITER = 10


def best_prior(models: Sequence[Any], clips: Sequence[np.ndarray]) -> Any:
    """The model (an ``AVHMM``) with the highest total audio log-likelihood of ``clips``."""
    if not models:
        raise ValueError("no models to choose a prior from")
    return max(models, key=lambda m: sum(m.score(A) for A in clips))


def pooled_hmm(prior: Any, clips: Sequence[np.ndarray], relevance: float = RELEVANCE,
               n_iter: int = N_ITER) -> Any:
    """An hmmlearn ``GaussianHMM`` (full covariances, the prior's states and topology) fitted by
    MAP-EM to the pooled ``clips`` with ``prior``'s audio HMM as the conjugate prior (module
    docstring; ``relevance``: tau)."""
    from hmmlearn.hmm import GaussianHMM

    if relevance <= 0 or not np.isfinite(relevance):
        raise ValueError(f"relevance must be a positive number of frames, not {relevance!r}")
    clips = [prior.check_audio(A) for A in clips]
    if not clips:
        raise ValueError("no clips to pool")
    pi0, A0 = np.asarray(prior.startprob_, float), np.asarray(prior.transmat_, float)
    mu0, cov0 = np.asarray(prior.audio_means_, float), np.asarray(prior.audio_covars_, float)
    K, D = mu0.shape
    hmm = GaussianHMM(n_components=K, covariance_type="full", n_iter=n_iter, tol=1e-3, init_params="",
                      params="stmc", means_prior=mu0, means_weight=relevance, covars_prior=relevance * cov0,
                      covars_weight=relevance + D, startprob_prior=1.0 + relevance * pi0,
                      transmat_prior=1.0 + relevance * A0, implementation="log")
    hmm.n_features = D
    hmm.startprob_, hmm.transmat_, hmm.means_, hmm.covars_ = pi0.copy(), A0.copy(), mu0.copy(), cov0.copy()
    # hmmlearn warns that a full-covariance model has more free parameters than a few clips have
    # frames; the conjugate prior is what keeps that well posed here.
    quiet = logging.getLogger("hmmlearn.base")
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        hmm.fit(np.concatenate(clips), [len(A) for A in clips])
    finally:
        quiet.setLevel(level)
    return hmm


class ActionExpert:
    """One pooled audio HMM per action (module docstring); ``fit`` returns self, ``models_`` maps
    each action that had clips to its ``GaussianHMM``."""

    def __init__(self, relevance: float = RELEVANCE, n_iter: int = N_ITER) -> None:
        self.relevance = relevance
        self.n_iter = n_iter

    def fit(self, bank: Any, clips: Sequence[tuple[np.ndarray, str]]) -> ActionExpert:
        """Per action of the labelled ``clips`` (features as the bank sees them), the pooled HMM
        with the bank's best-fitting model of that action as its prior."""
        by_action: dict[str, list[np.ndarray]] = {}
        for A, label in clips:
            by_action.setdefault(str(label), []).append(np.asarray(A, dtype=float))
        models: dict[str, Any] = {}
        for action, A_list in by_action.items():
            own = [e.model for e in bank.entries.values() if e.action == action]
            if not own:
                raise ValueError(f"the bank has no model of {action!r}")
            models[action] = pooled_hmm(best_prior(own, A_list), A_list, self.relevance, self.n_iter)
        self.models_ = models
        return self

    def scores(self, A: np.ndarray) -> Mapping[str, float]:
        """Per action, the per-frame log-likelihood of ``A`` under its pooled HMM."""
        A = np.asarray(A, dtype=float)
        return {a: float(m.score(A)) / max(len(A), 1) for a, m in self.models_.items()}
