"""What to animate an event with: the action classifier's posterior fused with the bank's.

The bank scores the event's MFCCs under every action's models; per action the best
log-likelihood, divided by the number of frames and by a temperature, is a log-softmax over
actions. The fused log-posterior of each action is ``log p_clf(action) + weight * log p_bank(action)``;
"other" has no bank model, so it gets the bank's mean log-probability (the bank neither argues for
nor against it), then all are renormalised. ``weight=0`` is the classifier alone; without a
classifier the bank's per-action likelihoods alone decide. Both sides are calibrated before
they meet: the classifier's posterior at its fitted temperature (``nsa.classify``), the bank's
through ``temperature`` (per-frame log-likelihoods are far too peaked as probabilities);
``nsa.research.classifier_cv.fit_fusion`` learns the bank temperature and the weight on
training folds. The classifier's open-set floor then decides on the fused posterior
(``ActionClassifier.decide``): an action below it, or an event far from every action's
features, is ``other``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nsa.classify import ActionClassifier, log_softmax
from nsa.live.ports import ModelBank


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


def per_action(bank: ModelBank, scores: Mapping[str, float]) -> dict[str, float]:
    """Per action, the best of ``scores`` (model name -> log-likelihood) among its models."""
    out: dict[str, float] = {}
    for name, s in scores.items():
        act = bank.entries[name].action
        if act is not None:
            out[act] = max(out.get(act, -np.inf), float(s))
    return out


def bank_action_loglik(bank: ModelBank, A: np.ndarray) -> dict[str, float]:
    """Per action, the best log-likelihood of ``A`` among the bank's models of that action."""
    return per_action(bank, bank.score(A))


@dataclass(frozen=True)
class Choice:
    """What to animate an event with: the action, the bank model (None: no model of it), the
    action's fused probability, and the probability of every action."""
    action: str
    model: str | None
    confidence: float
    probs: dict[str, float]

    def to_dict(self) -> dict[str, Any]:
        return {"action": self.action, "model": self.model, "confidence": self.confidence,
                "probs": self.probs}


def choose_model(bank: ModelBank, A: np.ndarray, classifier: ActionClassifier | None = None,
                 weight: float = 1.0, temperature: float = 1.0) -> Choice:
    """Classify an event's MFCCs ``A`` and pick the best-scoring bank model of that action.

    With a classifier, its posterior is fused with the bank's (``fuse``); without, the bank's
    per-action likelihoods alone decide. A bank without action labels (per-person) gives the
    best model overall, and the classifier's action.
    """
    scores = {n: float(s) for n, s in bank.score(A).items()}
    best_of = per_action(bank, scores)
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
    if classifier is not None:
        action, confidence = classifier.decide(lp, distance)
    models = [n for n in scores if bank.entries[n].action == action] if best_of else list(scores)
    model = max(models, key=scores.__getitem__) if models else None
    return Choice(action, model, confidence, probs)
