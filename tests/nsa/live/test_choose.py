"""Fusing the classifier with the bank (nsa.live.choose): weight 0 is the classifier alone, the
bank can overrule at weight 1, and the model chosen is the best-scoring one of the chosen action."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nsa.live.choose import bank_action_loglik, choose_model, fuse


def test_fuse_weight_zero_is_classifier_and_bank_can_overrule() -> None:
    classes = ["laugh", "sneeze", "other"]
    lp = np.log(np.array([0.6, 0.3, 0.1]))
    np.testing.assert_allclose(fuse(classes, lp, {"laugh": -100.0, "sneeze": -10.0}, 10, weight=0.0), lp)
    f = fuse(classes, lp, {"laugh": -100.0, "sneeze": -10.0}, 10, weight=1.0)
    assert np.argmax(f) == 1 and np.isclose(np.exp(f).sum(), 1.0)


@dataclass
class _Entry:
    action: str | None


class _Bank:
    """Only what choose_model reads: fixed scores per model, and each model's action."""

    def __init__(self, scores: dict[str, float], actions: dict[str, str | None]):
        self.scores, self.entries = scores, {n: _Entry(a) for n, a in actions.items()}

    def score(self, A: np.ndarray) -> dict[str, float]:
        return dict(self.scores)


def test_choose_model_takes_the_best_model_of_the_best_action() -> None:
    A = np.zeros((30, 13))
    bank = _Bank({"P1_laugh": -900.0, "P2_laugh": -880.0, "P1_yawn": -950.0, "P2_yawn": -700.0},
                 {"P1_laugh": "laugh", "P2_laugh": "laugh", "P1_yawn": "yawn", "P2_yawn": "yawn"})
    assert bank_action_loglik(bank, A) == {"laugh": -880.0, "yawn": -700.0}
    c = choose_model(bank, A)
    assert (c.action, c.model) == ("yawn", "P2_yawn")
    # per frame the yawn is 6 nats better: its posterior is the softmax of (-880, -700) / 30
    assert np.isclose(c.confidence, 1 / (1 + np.exp(-180 / 30)))
    assert np.isclose(sum(c.probs.values()), 1.0)


def test_a_per_person_bank_gives_its_best_model() -> None:
    bank = _Bank({"P1": -10.0, "P2": -5.0}, {"P1": None, "P2": None})
    c = choose_model(bank, np.zeros((5, 13)))
    assert (c.action, c.model, c.probs) == ("unknown", "P2", {})
