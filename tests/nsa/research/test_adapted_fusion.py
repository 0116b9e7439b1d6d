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


def test_the_synthetic_analogue_gives_each_speaker_one_action_and_each_fold_every_action() -> None:
    """tools/fusion_synthetic.py: as in ``nonverbal``, a speaker says one action only, and the
    protocol's folds (sorted speakers, alternating) still hold every action on both sides."""
    import importlib.util
    from pathlib import Path
    from types import SimpleNamespace

    from nsa.classify import default_features

    path = Path(__file__).resolve().parents[3] / "tools" / "fusion_synthetic.py"
    spec = importlib.util.spec_from_file_location("fusion_synthetic", path)
    assert spec is not None and spec.loader is not None
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    data = tool.one_action_world(SimpleNamespace(sr=16000, fps=60.0, features=default_features()),
                                 seed=0, speakers=8, takes=2, first=300)
    assert len(data.X) == 16 and all(A.ndim == 2 and len(A) >= 3 for A in data.X)
    for g in set(data.groups.tolist()):
        assert len(set(data.y[data.groups == g].tolist())) == 1
    for adapt_on, test in two_folds(data):
        assert set(data.y[adapt_on].tolist()) == set(data.y[test].tolist()) == {"laugh", "cry", "sneeze", "yawn"}


def test_within_fold_holds_only_that_adaptation_folds_clips(rng) -> None:
    """``--within-fold K`` (a choice among variants without the test folds): the set is fold K's
    adaptation clips, none of the other fold's speakers, and its own halves are speaker-disjoint."""
    from nsa.research.adapted_fusion import within_fold

    n = 80
    y = np.array(rng.choice(["laugh", "cry", "sneeze", "yawn"], n))
    groups = np.array([f"S{int(g):02d}" for g in rng.integers(0, 30, n)])
    data = LabelledSet([np.full((5, 13), float(i)) for i in range(n)], y, y, groups)
    for k, (adapt_on, test) in enumerate(two_folds(data)):
        sub = within_fold(data, k)
        assert sorted(int(A[0, 0]) for A in sub.X) == sorted(adapt_on.tolist())
        assert not set(sub.groups.tolist()) & set(groups[test].tolist())
        (a0, t0), _ = two_folds(sub)
        assert not set(sub.groups[a0].tolist()) & set(sub.groups[t0].tolist())


def test_the_report_has_the_action_experts_columns() -> None:
    acc = lambda a: {"accuracy": a}  # noqa: E731
    fold = {"fold": 0, "adapt_clips": 40, "test_clips": 40, "classifier": acc(0.8), "bank": acc(0.4),
            "bank_performer": acc(0.5), "expert": acc(0.6), "stacked_expert": acc(0.9),
            "stacking": {"expert": {"alpha": 1.1, "weight": 0.3, "bias": [0, 0, 0, 0]}}}
    af = {"folds": [fold, {**fold, "fold": 1}], "inner_folds": 3, "normalise": "cmvn", "classifier": 0.8,
          "bank": 0.4, "bank_performer": 0.5, "expert": 0.6, "stacked_expert": 0.9}
    text = "\n".join(adapted_fusion_markdown(af, "stacked_expert"))
    assert "action expert alone" in text and "**0.900 (1.10, 0.30)**" in text
    assert "+10.0 points (target +3: met)" in text


def test_complementarity_counts_what_a_fusion_could_fix() -> None:
    from nsa.research.adapted_fusion import complementarity

    labels = ["laugh", "cry", "sneeze", "yawn"]
    y = np.array(["laugh", "cry", "sneeze", "yawn"], dtype=object)
    lp = np.log(np.array([[0.9, 0.1, 0, 0], [0.7, 0.3, 0, 0], [0, 0, 1.0, 0], [0, 0, 0.2, 0.8]]) + 1e-30)
    other = np.array(["cry", "cry", "laugh", "yawn"], dtype=object)  # right on the classifier's one error
    c = complementarity(y, lp, other, labels)
    assert c["classifier_errors"] == 1 and c["other_right_on_them"] == 1
    assert c["other_wrong_where_classifier_right"] == 2 and c["either_right"] == 1.0
    assert np.isclose(c["median_error_margin_nats"], np.log(0.7 / 0.3))
