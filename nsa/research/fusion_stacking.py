"""The bank as an action expert, and a stacked fusion of it with the action classifier (research:
nothing shipped uses them; docs/results/adapted_fusion.md, docs/results/fusion_synthetic.md).

**Why the bank's raw choice is a voice detector.** The bank holds one model per (performer,
action). The shipped per-action score is the best of that action's models (``nsa.live.choose.per_action``,
``best_per_frame``):
``max_p log p(x | p, a)``. Most of a clip's likelihood is the voice and the channel, not the
action, so the maximum first picks the performer whose voice is nearest, and the action is then
whatever that performer's best model is: one performer model that fits a voice well argues for
its action on every clip of that voice.

**Performer-normalised scores** (``performer_normalised``) compare actions with the voice held
fixed: for each performer, the log-posterior of each action among that performer's own models
(``log p(x|p,a) - log sum_a' p(x|p,a')``, per frame), then the mean over performers. A
performer whose voice fits raises all of its actions alike and so cancels; what is left is
which action the models agree on, whatever the voice.

**Stacked fusion** (``Stacking``, fitted by ``fit_stacking``): a multinomial logistic
regression on the two experts' per-action scores: a scale, the bank's weight relative to the
classifier, and one offset per action on the bank's side (linear logistic fusion, as in speaker
recognition's score fusion):

    z_a = alpha * (log p_clf(a) + w * (s_bank(a) + b_a))

Fitted on out-of-fold scores of the adaptation clips (never on the clips it is then used on),
with an L2 prior centred on the classifier alone (alpha = 1, w = 0, b = 0): with ~40 clips
the data must argue for the bank before it gets weight. The prior is on the *relative* weight
``w``: ``alpha`` only calibrates (an over-confident classifier's few confident errors pull it far
below 1), and a prior on the bank's absolute weight ``alpha * w`` would then hand the bank a
large relative weight for free. The offsets correct the bank's own action bias (one action's
models fitting every voice better) and are scaled by ``w``, so ``w = 0`` is exactly the
classifier's choice: an offset on the classifier's side, fitted on 40 clips, would move its
decisions even when the bank is worthless. "other" (no bank model) gets the
bank's mean score, as in ``nsa.live.choose.fuse``.

**A robust classifier likelihood** (``mix``): a few confident out-of-fold errors (log-posterior
of the truth near the -50 clamp) dominate the log-loss, pull ``alpha`` toward 0 and, with the
prior on ``w``, price out any bank weight (docs/results/adapted_fusion.md, "Session 23: F"). With
``mix = eps`` the classifier's posterior is first mixed with the uniform one,
``p' = (1 - eps) p + eps / C`` ("right with probability 1 - eps, else no information"), so one
error costs at most ``log(C / eps)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import logsumexp

from nsa.classify import log_softmax
from nsa.live.choose import best_per_frame

L2 = 1.0  # strength of the prior toward the classifier alone (in clips' worth of log-loss)


def mixed(clf_lp: np.ndarray, mix: float) -> np.ndarray:
    """Log of ``(1 - mix) p + mix / C`` for the log-posteriors ``clf_lp`` (``(..., C)``)."""
    lp = np.maximum(np.asarray(clf_lp, dtype=float), -50.0)
    if not 0.0 <= mix < 1.0:
        raise ValueError(f"mix must be in [0, 1), not {mix!r}")
    if mix == 0.0:
        return lp
    return np.logaddexp(np.log1p(-mix) + lp, np.log(mix / lp.shape[-1]))


def _table(entries: Mapping[str, Any], scores: Mapping[str, float]) -> tuple[list[str], list[str], np.ndarray]:
    """(performers, actions, (P, A) scores) of the models with a person and an action; a
    performer lacking a model of some action is left out (its posterior would not compare)."""
    acts = sorted({e.action for n, e in entries.items() if n in scores and e.action is not None})
    cell = {(e.person, e.action): float(scores[n]) for n, e in entries.items()
            if n in scores and e.action is not None and e.person is not None}
    perfs = sorted({p for p, _ in cell if all((p, a) in cell for a in acts)})
    return perfs, acts, np.array([[cell[(p, a)] for a in acts] for p in perfs]).reshape(len(perfs), len(acts))


def performer_normalised(entries: Mapping[str, Any], scores: Mapping[str, float], n_frames: int) -> dict[str, float]:
    """Per action, the mean over performers of its per-frame log-posterior among that
    performer's models (module docstring). ``entries``: the bank's (``person``, ``action``);
    ``scores``: model name -> log-likelihood. Empty when no performer has every action."""
    perfs, acts, M = _table(entries, scores)
    if not perfs:
        return {}
    M = M / max(n_frames, 1)
    return dict(zip(acts, (M - logsumexp(M, axis=1, keepdims=True)).mean(axis=0).tolist()))


BANK_SCORES = {"performer": performer_normalised, "max": best_per_frame}


def _bank_matrix(classes: Sequence[str], bank: Sequence[Mapping[str, float]]) -> np.ndarray:
    """(N, C) bank scores over ``classes``; a class without a bank score gets the clip's mean."""
    out = np.zeros((len(bank), len(classes)))
    for i, d in enumerate(bank):
        mean = float(np.mean(list(d.values()))) if d else 0.0
        out[i] = [d.get(c, mean) for c in classes]
    return out


@dataclass(frozen=True)
class Stacking:
    """``z_a = alpha * (clf_lp[a] + weight * (bank[a] + bias[a]))`` (module docstring). The default
    (1, 0, no bias) is the classifier alone."""
    classes: tuple[str, ...]
    alpha: float = 1.0
    weight: float = 0.0
    bias: tuple[float, ...] = field(default=())
    scores: str = "performer"  # which bank score (BANK_SCORES) the weight weighs
    mix: float = 0.0  # the classifier's posterior mixed with the uniform one first (``mixed``)

    def log_proba(self, clf_lp: np.ndarray, bank: Mapping[str, float]) -> np.ndarray:
        """The fused log-posterior over ``classes`` of one clip."""
        z = mixed(clf_lp, self.mix)
        if self.weight != 0 and bank:
            z = z + self.weight * (_bank_matrix(self.classes, [bank])[0] + (np.asarray(self.bias) if self.bias else 0.0))
        z = self.alpha * z
        return log_softmax(z)

    def to_dict(self) -> dict[str, Any]:
        return {"classes": list(self.classes), "alpha": self.alpha, "weight": self.weight,
                "bias": list(self.bias), "scores": self.scores, "mix": self.mix}


def fit_stacking(classes: Sequence[str], clf_lp: np.ndarray, bank: Sequence[Mapping[str, float]],
                 y: Sequence[str], scores: str = "performer", l2: float = L2, prior: str = "relative",
                 mix: float = 0.0) -> Stacking:
    """The ``Stacking`` maximising the log-likelihood of ``y`` on out-of-fold scores (``clf_lp``:
    (N, C) classifier log-posteriors over ``classes``; ``bank``: per clip, the bank's per-action
    scores of kind ``scores``), minus ``l2`` times the squared distance of (alpha, w, bias) from
    the classifier alone (1, 0, 0). ``prior="absolute"`` puts the prior on the bank's absolute
    weight ``alpha * w`` instead of ``w`` (the first form tried; module docstring). The first
    class's bias is 0 (softmax is shift-invariant); alpha and w are >= 0 (a likelihood that
    argued against its own action would be a broken expert, not one to turn around on 40 clips).
    ``mix``: the classifier's posteriors are first mixed with the uniform one (``mixed``)."""
    from scipy.optimize import minimize

    if prior not in ("relative", "absolute"):
        raise ValueError(f"prior must be 'relative' or 'absolute', not {prior!r}")
    classes = tuple(classes)
    C = mixed(clf_lp, mix)
    B = _bank_matrix(classes, bank)
    yi = np.array([classes.index(str(c)) for c in y])
    rows = np.arange(len(yi))

    def loss(th: np.ndarray) -> float:
        z = th[0] * (C + th[1] * (B + np.r_[0.0, th[2:]]))
        nll = -(z[rows, yi] - logsumexp(z, axis=1)).sum()
        w = th[1] if prior == "relative" else th[0] * th[1]
        return float(nll + l2 * ((th[0] - 1.0) ** 2 + w ** 2 + np.sum(th[2:] ** 2)))

    bounds = [(0.0, None), (0.0, None)] + [(None, None)] * (len(classes) - 1)
    th = minimize(loss, np.r_[1.0, 0.0, np.zeros(len(classes) - 1)], method="L-BFGS-B", bounds=bounds).x
    return Stacking(classes, float(th[0]), float(th[1]), (0.0, *map(float, th[2:])), scores, mix)
