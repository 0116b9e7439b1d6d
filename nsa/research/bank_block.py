"""The bank as a feature extractor for the classifier after ``nsa adapt`` (research; issue 9,
"fused with the classifier >= classifier alone + 3 points"; docs/results/fusion_synthetic.md).

A clip's total log-likelihood under a model is mostly its voice and channel. What the bank has
that the clip classifier (statistics over the whole clip) lacks is time: which action the models
agree on frame by frame, and where in the clip. ``posteriorgram`` gives, per frame, each
action's log-posterior among each performer's own models (the voice held fixed, as
``nsa.research.fusion_stacking.performer_normalised`` does for the whole clip), averaged over
performers; ``posteriorgram_block`` summarises it per clip: the mean in each third of the clip
(onset, body, end) and the fraction of frames each action wins.

``BlockStacking`` learns how much of that block to add to the classifier's log-posteriors:

    z_a = alpha * log p_clf(a) + W_a . f + b_a

(``f`` standardised on the fitting clips), by maximum likelihood on out-of-fold scores with an
L2 prior on (alpha - 1, W, b), so that with no evidence it is the classifier alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.special import logsumexp

from nsa.classify import log_softmax

THIRDS = 3
L2 = 1.0


def frame_loglik(model: Any, A: np.ndarray) -> np.ndarray:
    """``(T,)``: each frame's increment of the audio HMM's forward log-likelihood
    (``log p(a_1..a_t) - log p(a_1..a_{t-1})``; they sum to ``model.score(A)``)."""
    from hmmlearn import _hmmc

    lb = np.ascontiguousarray(model.audio_log_frameprob(A), dtype=np.float64)
    start = np.ascontiguousarray(model.startprob_, dtype=np.float64)
    trans = np.ascontiguousarray(model.transmat_, dtype=np.float64)
    _, fwd = _hmmc.forward_log(start, trans, lb)
    total = logsumexp(fwd, axis=1)
    return np.diff(total, prepend=0.0)


def posteriorgram(bank: Any, A: np.ndarray, actions: Sequence[str]) -> np.ndarray:
    """``(T, len(actions))``: per frame, the log-posterior of each action among each performer's
    own models (from ``frame_loglik``), averaged over the performers that have every action."""
    cells = {(e.person, e.action): n for n, e in bank.entries.items()
             if e.person is not None and e.action in actions}
    perfs = sorted({p for p, _ in cells if all((p, a) in cells for a in actions)})
    if not perfs:
        raise ValueError("no performer of the bank has a model of every action")
    L = np.stack([[frame_loglik(bank.entries[cells[(p, a)]].model, A) for a in actions] for p in perfs])
    L = np.transpose(L, (0, 2, 1))                              # (P, T, A)
    return (L - logsumexp(L, axis=2, keepdims=True)).mean(axis=0)


def posteriorgram_block(pg: np.ndarray) -> np.ndarray:
    """A clip's ``posteriorgram`` summarised: the mean log-posterior of each action in each third
    of the clip, then the fraction of frames each action wins: ``(len(actions) * (THIRDS + 1),)``."""
    parts = np.array_split(pg, THIRDS)
    means = [p.mean(axis=0) if len(p) else pg.mean(axis=0) for p in parts]
    wins = np.bincount(pg.argmax(axis=1), minlength=pg.shape[1]) / len(pg)
    return np.concatenate([*means, wins])


class BlockStacking:
    """The classifier's log-posteriors plus a learned linear term on a feature block (module
    docstring). ``l2``: the prior's strength, in clips' worth of log-loss."""

    def __init__(self, l2: float = L2) -> None:
        self.l2 = l2

    def fit(self, clf_lp: np.ndarray, F: np.ndarray, y: Sequence[int]) -> BlockStacking:
        """``clf_lp``: (N, C) out-of-fold classifier log-posteriors; ``F``: (N, K) blocks;
        ``y``: class indices into the C columns."""
        from scipy.optimize import minimize

        C = np.maximum(np.asarray(clf_lp, dtype=float), -50.0)
        F = np.asarray(F, dtype=float)
        n, c = C.shape
        k = F.shape[1]
        self.mean_ = F.mean(axis=0)
        self.scale_ = np.maximum(F.std(axis=0), 1e-6)
        Z = (F - self.mean_) / self.scale_
        yi = np.asarray(y, dtype=int)
        rows = np.arange(n)

        def unpack(th: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
            return float(th[0]), th[1:1 + c * k].reshape(c, k), th[1 + c * k:]

        def loss(th: np.ndarray) -> tuple[float, np.ndarray]:
            alpha, W, b = unpack(th)
            z = alpha * C + Z @ W.T + b
            lse = logsumexp(z, axis=1)
            P = np.exp(z - lse[:, None])
            P[rows, yi] -= 1.0                                # d nll / d z
            nll = float(lse.sum() - z[rows, yi].sum())
            pen = (alpha - 1.0) ** 2 + np.sum(W ** 2) + np.sum(b ** 2)
            g = np.concatenate([[np.sum(P * C) + 2 * self.l2 * (alpha - 1.0)],
                                (P.T @ Z + 2 * self.l2 * W).ravel(), P.sum(0) + 2 * self.l2 * b])
            return nll + self.l2 * pen, g

        th0 = np.r_[1.0, np.zeros(c * k + c)]
        th = minimize(loss, th0, jac=True, method="L-BFGS-B", bounds=[(0.0, None)] + [(None, None)] * (c * k + c)).x
        self.alpha_, self.W_, self.b_ = unpack(th)
        return self

    def log_proba(self, clf_lp: np.ndarray, f: np.ndarray) -> np.ndarray:
        """The fused log-posterior over the classes of one clip."""
        z = self.alpha_ * np.maximum(np.asarray(clf_lp, dtype=float), -50.0)
        return log_softmax(z + self.W_ @ ((np.asarray(f, dtype=float) - self.mean_) / self.scale_) + self.b_)
