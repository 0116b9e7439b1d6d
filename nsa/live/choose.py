"""What to animate an event with: the action classifier's posterior fused with the bank's.

The bank scores the event's MFCCs under every action's models; per action the best
log-likelihood, divided by the number of frames and by a temperature, is a log-softmax over
actions. The fused log-posterior of each action is ``log p_clf(action) + weight * log p_bank(action)``;
"other" has no bank model, so it gets the bank's mean log-probability (the bank neither argues for
nor against it), then all are renormalised. ``weight=0`` is the classifier alone; without a
classifier the bank's per-action likelihoods alone decide. Both sides are calibrated before
they meet: the classifier's posterior at its fitted temperature (``nsa.classify``), the bank's
through ``temperature`` (per-frame log-likelihoods are far too peaked as probabilities);
``fit_fusion`` learns the bank temperature and the weight on
training folds. The classifier's open-set floor then decides on the fused posterior
(``ActionClassifier.decide``): an action below it, or an event far from every action's
features, is ``other``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nsa.classify import ActionClassifier, log_softmax, temperature_fit
from nsa.errors import InputError
from nsa.features import frame_weights
from nsa.hmm import viterbi
from nsa.live.channel_rank import CHANNEL_RANKS, channel_norm, descriptors
from nsa.live.ports import ModelBank

# How the chosen action's models are ranked (never the action itself): "all" frames, or "active",
# the frames at least the front end's active threshold over the tracked floor, the others
# marginalised out of the forward likelihood (missing-data scoring, Cooke et al. 2001), so that
# the noise's or a room tail's cepstra in the pauses do not vote for a performer; or "channel" /
# "channel-snr", every frame with each model's dependence on the recording's channel taken out
# (nsa.live.channel_rank: H-norm on the recording's SNR and RT60, or its SNR alone), or
# "channel-active", the same on the active frames' scores.
RANKS = ("all", "active", *CHANNEL_RANKS)
DEFAULT_RANK = "all"


def fuse(classes: Sequence[str], clf_log_proba: np.ndarray, bank_action_loglik: Mapping[str, float],
         n_frames: int, weight: float = 1.0, temperature: float = 1.0) -> np.ndarray:
    """Fused log-posterior over ``classes`` (see the module docstring)."""
    lp = np.asarray(clf_log_proba, dtype=float).copy()
    if weight == 0 or not bank_action_loglik:
        return lp
    acts = [c for c in classes if c in bank_action_loglik]
    z = np.array([bank_action_loglik[a] for a in acts]) / (max(n_frames, 1) * temperature)
    bank_lp = dict(zip(acts, log_softmax(z)))
    mean_lp = float(np.mean(list(bank_lp.values())))
    for i, c in enumerate(classes):
        lp[i] += weight * bank_lp.get(c, mean_lp)
    return log_softmax(lp)


FUSION_WEIGHTS = (0.0, 0.1, 0.3, 1.0, 3.0)


def fit_fusion(clf_lp: np.ndarray, ll: Sequence[Mapping[str, float]], n_frames: Sequence[int],
               y: np.ndarray, labels: Sequence[str], weights: Sequence[float] = FUSION_WEIGHTS) -> tuple[float, float]:
    """(bank temperature, fusion weight) from training-fold scores: the temperature maximises the
    likelihood of the bank's per-action posterior on the fold's target clips; the weight the
    fold's accuracy of the fused argmax (``clf_lp``: out-of-fold classifier log-posteriors over
    ``labels``; ties go to the smaller weight)."""
    acts = [a for a in labels if a in ll[0]]
    tgt = np.flatnonzero(np.isin(y, acts))
    Z = np.array([[ll[int(i)][a] / max(n_frames[int(i)], 1) for a in acts] for i in tgt])
    temp = temperature_fit(Z, np.array([acts.index(str(y[i])) for i in tgt])) if len(tgt) else 1.0
    best = (-1.0, 0.0)
    for w in weights:
        pred = [labels[int(np.argmax(fuse(labels, clf_lp[i], ll[i], n_frames[i], w, temp)))] for i in range(len(y))]
        acc = float(np.mean(np.array(pred) == y))
        if acc > best[0] + 1e-12:
            best = (acc, float(w))
    return temp, best[1]


def best_per_frame(entries: Mapping[str, Any], scores: Mapping[str, float], n_frames: int) -> dict[str, float]:
    """Per action, the best per-frame log-likelihood among its models (the raw score ``per_action`` uses)."""
    out: dict[str, float] = {}
    for n, s in scores.items():
        act = entries[n].action
        if act is not None:
            out[act] = max(out.get(act, -np.inf), float(s) / max(n_frames, 1))
    return out


def per_action(bank: ModelBank, scores: Mapping[str, float]) -> dict[str, float]:
    """Per action, the best of ``scores`` (model name -> log-likelihood) among its models."""
    return best_per_frame(bank.entries, scores, 1)


def bank_action_loglik(bank: ModelBank, A: np.ndarray) -> dict[str, float]:
    """Per action, the best log-likelihood of ``A`` among the bank's models of that action."""
    return per_action(bank, bank.score(A))


def blend(ranked: Sequence[tuple[str, float]], temperature: float, top_k: int,
          min_weight: float = 0.0) -> list[tuple[str, float]]:
    """Weights over an action's models (``Choice.ranked``: name, per-frame log-likelihood, best
    first) for replay's blend of near-tied models: a softmax of the per-frame log-likelihoods at
    ``temperature`` (nats per frame), kept to the ``top_k`` best and to those of at least
    ``min_weight``, renormalised to sum to 1. A clear winner gets (nearly) all the weight; models
    within about ``temperature`` of each other share it, so the blend moves smoothly when noise
    or a room shifts their scores instead of flipping from one model to the other."""
    if not ranked:
        return []
    if temperature <= 0 or top_k < 1 or not 0 <= min_weight < 1:
        raise ValueError(f"blend needs temperature > 0, top_k >= 1 and 0 <= min_weight < 1; got "
                         f"{temperature}, {top_k}, {min_weight}")
    top = list(ranked)[:top_k]
    ll = np.array([v for _, v in top], dtype=float)
    w = np.exp((ll - ll.max()) / temperature)
    w /= w.sum()
    kept = [(n, float(x)) for i, ((n, _), x) in enumerate(zip(top, w)) if i == 0 or (x > 0 and x >= min_weight)]
    total = sum(x for _, x in kept)
    return [(n, x / total) for n, x in kept]


@dataclass(frozen=True)
class Choice:
    """What to animate an event with: the action, the bank model (None: no model of it), the
    action's fused probability, and the probability of every action. ``ranked``: the action's
    models (all of them for a bank without action labels) with their per-frame log-likelihoods,
    best first (``model`` is the first); ``blend`` turns it into weights."""
    action: str
    model: str | None
    confidence: float
    probs: dict[str, float]
    ranked: tuple[tuple[str, float], ...] = ()
    gated_by: str | None = None  # the classifier's gate that made the event ``other`` (``ActionClassifier.gated_by``)

    def to_dict(self) -> dict[str, Any]:
        return {"action": self.action, "model": self.model, "confidence": self.confidence,
                "probs": self.probs}


def active_frames(A: np.ndarray, bank: ModelBank) -> np.ndarray | None:
    """The frames ``rank="active"`` scores on (weight >= 0.5 in ``frame_weights``: the active
    threshold itself), None when that is every frame or fewer than three."""
    mask = frame_weights(A, bank.features) >= 0.5
    n = int(mask.sum())
    return None if n < 3 or n == len(A) else mask


def masked_loglik(bank: ModelBank, name: str, A: np.ndarray, mask: np.ndarray) -> float:
    """The forward log-likelihood of the frames ``mask`` keeps, the others marginalised (their
    emission log-probability 0, the transitions still run through them)."""
    m = bank.model(name)
    lf = m.audio_log_frameprob(A)
    lf[~mask] = 0.0
    ls, lt = m.log_params()
    return float(viterbi.forward_logprob(ls, lt, lf))


def active_loglik(bank: ModelBank, name: str, A: np.ndarray) -> float:
    """Model ``name``'s per-frame score as rank="active" ranks: per active frame, the pauses
    marginalised (all frames when ``active_frames`` says so)."""
    mask = active_frames(A, bank)
    if mask is None:
        return bank.model(name).score(A) / max(len(A), 1)
    return masked_loglik(bank, name, A, mask) / int(mask.sum())


def choose_model(bank: ModelBank, A: np.ndarray, classifier: ActionClassifier | None = None,
                 weight: float = 1.0, temperature: float = 1.0, rank: str | None = None,
                 recording: np.ndarray | None = None) -> Choice:
    """Classify an event's MFCCs ``A`` and pick the best-scoring bank model of that action.

    With a classifier, its posterior is fused with the bank's (``fuse``); without, the bank's
    per-action likelihoods alone decide. A bank without action labels (per-person) gives the
    best model overall, and the classifier's action. ``rank`` (``RANKS``; default
    ``DEFAULT_RANK``): how the chosen action's models are ranked; the action is chosen on every
    frame either way. A channel rank reads the channel from ``recording``'s features (the whole
    recording the event is from; the event's own without it).
    """
    rank = DEFAULT_RANK if rank is None else rank
    if rank not in RANKS:
        raise ValueError(f"rank must be one of {RANKS}, got {rank!r}")
    scores = {n: float(s) for n, s in bank.score(A).items()}
    best_of = per_action(bank, scores)
    if rank in CHANNEL_RANKS and not best_of:
        raise InputError(f"rank {rank!r} ranks an action's models, and this bank's models have no "
                         "action labels (a per-person bank): use rank 'all' or 'active'", field="rank")
    if classifier is not None:
        classes = list(classifier.classes_)
        clf_lp, distance = classifier.log_proba_and_distance(A)
        lp = fuse(classes, clf_lp, best_of, len(A), weight, temperature)
    elif best_of:
        classes = list(best_of)
        lp = log_softmax(np.array([best_of[c] for c in classes]) / (max(len(A), 1) * temperature))
    else:
        return Choice("unknown", max(scores, key=scores.__getitem__), 1.0, {})
    probs = {c: float(np.exp(v)) for c, v in zip(classes, lp)}
    action = max(probs, key=probs.__getitem__)
    confidence = probs[action]
    gated_by = None
    if classifier is not None:
        action, confidence, gated_by = classifier.gate_and_why(A, *classifier.decide(lp, distance))
    models = [n for n in scores if bank.entries[n].action == action] if best_of else list(scores)
    active = rank == "active" or (rank in CHANNEL_RANKS and CHANNEL_RANKS[rank][1] == "active")
    mask = active_frames(A, bank) if active else None
    if mask is None:
        per_frame = {n: scores[n] / max(len(A), 1) for n in models}
    else:
        per_frame = {n: masked_loglik(bank, n, A, mask) / int(mask.sum()) for n in models}
    if rank in CHANNEL_RANKS and models:
        norm = channel_norm(bank, rank, (lambda n, X: active_loglik(bank, n, X)) if active else None)
        phi = descriptors(A if recording is None else recording, bank)
        per_frame = {n: v - norm.correction(n, action, phi) for n, v in per_frame.items()}
    ranked = sorted(models, key=per_frame.__getitem__, reverse=True)
    return Choice(action, ranked[0] if ranked else None, confidence, probs,
                  tuple((n, per_frame[n]) for n in ranked), gated_by)
