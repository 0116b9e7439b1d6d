"""The fusion-after-adapt protocol's folds and report (the scores' behaviour: tests/nsa/live/test_fusion.py)."""

from __future__ import annotations

import numpy as np

from nsa.research.adapted_fusion import adapted_fusion_markdown, two_folds
from nsa.research.classifier_cv import LabelledSet


def test_two_folds_are_speaker_disjoint_and_hold_every_target_once(rng) -> None:
    n = 60
    y = np.array(rng.choice(["laugh", "cry", "sneeze", "yawn", "cough"], n))
    groups = np.array([f"S{int(g):02d}" for g in rng.integers(0, 25, n)])
    data = LabelledSet([np.zeros((5, 13))] * n, y, y, groups)
    (a0, t0), (a1, t1) = two_folds(data)
    targets = set(np.flatnonzero(y != "cough").tolist())
    assert set(a0.tolist()) == set(t1.tolist()) and set(a1.tolist()) == set(t0.tolist())
    assert set(a0.tolist()) | set(t0.tolist()) == targets and not set(a0.tolist()) & set(t0.tolist())
    assert not set(groups[a0].tolist()) & set(groups[t0].tolist())


def test_the_report_names_the_gain_of_the_method() -> None:
    acc = lambda a: {"accuracy": a}  # noqa: E731
    st = {k: {"alpha": 1.0, "weight": 0.2, "bias": [0, 0, 0, 0]} for k in ("performer", "max", "performer_absolute")}
    fold = {"fold": 0, "adapt_clips": 40, "test_clips": 40, "classifier": acc(0.8), "bank": acc(0.4),
            "bank_performer": acc(0.5), "fused_learned": acc(0.8), "bank_temperature": 2.0, "weight": 0.0,
            "stacked": acc(0.85), "stacked_max": acc(0.8), "stacked_absolute": acc(0.8), "stacking": st,
            "fused_fixed": {"0": 0.8, "1": 0.7}}
    af = {"folds": [fold, {**fold, "fold": 1}], "inner_folds": 3, "normalise": True, "classifier": 0.8, "bank": 0.4,
          "bank_performer": 0.5, "fused_learned": 0.8, "stacked": 0.85, "stacked_max": 0.8, "stacked_absolute": 0.8}
    text = "\n".join(adapted_fusion_markdown(af))
    assert "+5.0 points (target +3: met)" in text
    assert "speaker-normalised" in text
    assert "+0.0 points" in "\n".join(adapted_fusion_markdown({**af, "stacked": 0.8}))
