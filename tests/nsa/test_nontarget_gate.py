"""The cough-and-sigh gate (``nsa.nontarget_gate``): each kind's limit is label-conditional, so a
fresh target of every action is gated near the budget even when one action lies close to a kind
(a sneeze to a cough) and a single pooled limit would sit on that action's tail; fresh coughs and
sighs are gated; the classifier asks it about the action it named and calls a gated event
``other``; its file round-trips; bad records and input are one-line errors."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.classify import ActionClassifier
from nsa.errors import InputError, ModelFileError
from nsa.nontarget_gate import KINDS, NontargetGate, nontarget_features

FPS = 60.0
D = 13
ACTS = ("laugh", "cry", "sneeze", "yawn")


def _event(rng: np.random.Generator, label: str) -> np.ndarray:
    """Toy front-end frames: an energy envelope (nats above the floor) and cepstra per label.
    Laughs: calls at 4-5 /s; cries: two long units; yawns: one long swell; sneezes: one burst
    after a quiet build; coughs: one to three short bursts with a vowel-like cepstrum; sighs: a
    long falling swell. A cough is made close to a sneeze and a sigh to a yawn."""
    span = {"laugh": (1.5, 2.5), "cry": (2.0, 3.5), "sneeze": (0.6, 1.2), "yawn": (2.5, 4.0),
            "cough": (0.5, 1.2), "sigh": (2.0, 3.5)}[label]
    T = int(rng.uniform(*span) * FPS)
    t = np.arange(T) / FPS
    e = np.full(T, 0.3)
    cep = {"laugh": 0.0, "cry": 1.5, "sneeze": -1.5, "yawn": 3.0, "cough": -0.7, "sigh": 2.3}[label]
    C = rng.normal(cep, 1.0, (T, D - 1)) * 0.3 + cep
    if label in KINDS:  # the vowel-like colour of the open tract: one cepstral column apart
        C[:, 4 + KINDS.index(label)] += 1.5
    if label == "laugh":
        for c in np.arange(0.1, T / FPS - 0.1, 1 / rng.uniform(4, 5)):
            e = np.maximum(e, 0.3 + 6 * np.exp(-0.5 * ((t - c) / 0.05) ** 2))
    elif label == "cry":
        for c in (0.3 * T / FPS, 0.75 * T / FPS):
            e = np.maximum(e, 0.3 + 5 * np.exp(-0.5 * ((t - c) / 0.3) ** 2))
    elif label in ("yawn", "sigh"):
        e = 0.3 + 6 * np.exp(-0.5 * ((t - rng.uniform(0.4, 0.7) * T / FPS) / (0.25 * T / FPS)) ** 2)
        if label == "sigh":
            e *= np.clip(1.4 - t / (T / FPS), 0.2, 1.0)
    else:
        n = 1 if label == "sneeze" else int(rng.integers(1, 4))
        for c in np.linspace(0.45 * T / FPS, 0.85 * T / FPS, n):
            e = np.maximum(e, 0.3 + 7 * np.exp(-np.clip(t - c, 0, None) / 0.08) * (t >= c))
        if label == "sneeze":
            e = np.maximum(e, 0.3 + 2 * np.clip(t / (0.45 * T / FPS), 0, 1) * (t < 0.45 * T / FPS))
    return np.column_stack([e + rng.normal(0, 0.05, T), C])


def _toy_set(rng: np.random.Generator, speakers: int) -> tuple[list[np.ndarray], list[str], list[str]]:
    X, y, g = [], [], []
    for s in range(speakers):
        for label in ACTS + KINDS:
            X.append(_event(rng, label))
            y.append(label)
            g.append(f"S{s}")
    return X, y, g


@pytest.fixture(scope="module")
def fitted() -> NontargetGate:
    rng = np.random.default_rng(2024)
    print("[seed] toy cough-and-sigh set: 2024")
    return NontargetGate(FPS, alpha=0.05).fit(*_toy_set(rng, 80))


def test_fresh_targets_are_gated_near_the_budget_per_action_and_coughs_and_sighs_are_gated(fitted, seed: int) -> None:
    rng = np.random.default_rng(seed)
    X, y, _ = _toy_set(rng, 60)
    for label in ACTS:  # asked with the true action: each kind at most alpha per action (+ sampling slack)
        rate = np.mean([fitted.gated(A, label) is not None for A, v in zip(X, y) if v == label])
        assert rate <= 2 * 0.05 + 0.06, (label, rate)
    for kind, asked in (("cough", "sneeze"), ("sigh", "yawn")):  # asked as the action each is close to
        rate = np.mean([fitted.gated(A, asked) is not None for A, v in zip(X, y) if v == kind])
        assert rate >= 0.6, (kind, rate)
    assert set(fitted.gates_) == set(KINDS)
    assert all(set(g.limits_) == set(ACTS) for g in fitted.gates_.values())
    assert fitted.gated(X[0], "other") is None  # not an action: never asked


def test_label_conditional_limits_gate_more_than_one_pooled_limit(fitted, seed: int) -> None:
    # The pooled limit (the largest action's, as one limit for every action would have to be to
    # keep each action within budget) is set by the sneezes, the action nearest a cough; asked as
    # a laugh, a cough then passes where its laugh limit gates it.
    rng = np.random.default_rng(seed)
    coughs = [_event(rng, "cough") for _ in range(60)]
    gate = fitted.gates_["cough"]
    assert gate.limits_["laugh"] < gate.limits_["sneeze"] == gate.limit_
    own = np.mean([fitted.gated(A, "laugh") == "cough" for A in coughs])
    pooled = np.mean([gate.score(A) > gate.limit_ for A in coughs])
    assert own >= pooled and own >= 0.9


def test_the_classifier_calls_a_gated_event_other_and_its_file_round_trips(fitted, tmp_path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    X, y, g = _toy_set(rng, 12)
    keep = [i for i, v in enumerate(y) if v in ACTS]
    clf = ActionClassifier(fps=FPS, max_false_reject=0.0).fit([X[i] for i in keep], [y[i] for i in keep],
                                                             [g[i] for i in keep])
    coughs = [A for A, v in zip(X, y) if v == "cough"]
    plain = [clf.predict(A)[0] for A in coughs]
    clf.with_nontarget_gate(fitted)
    gated = [clf.predict(A)[0] for A in coughs]
    assert gated.count("other") > plain.count("other")
    back = ActionClassifier.load(clf.save(tmp_path / "clf"))
    assert back.nontarget_gate_ is not None and back.speech_gate_ is None
    assert [back.predict(A) for A in X] == [clf.predict(A) for A in X]
    label, conf = clf.predict(coughs[gated.index("other")])
    assert label == "other" and 0.0 <= conf <= 1.0


def test_bad_records_and_input_are_one_line_errors(fitted) -> None:
    arrays, meta = fitted.to_record()
    with pytest.raises(ModelFileError, match="version 99"):
        NontargetGate.from_record({**meta, "version": 99}, arrays)
    with pytest.raises(ModelFileError, match="malformed cough-and-sigh gate record"):
        NontargetGate.from_record({**meta, "gates": {"snore": meta["gates"]["cough"]}}, arrays)
    with pytest.raises(ModelFileError, match="malformed"):
        NontargetGate.from_record(meta, {k: v for k, v in arrays.items() if not k.startswith("sigh_")})
    again = NontargetGate.from_record(meta, arrays)
    A = _event(np.random.default_rng(0), "cough")
    assert again.gated(A, "sneeze") == fitted.gated(A, "sneeze")
    with pytest.raises(InputError, match="not fitted"):
        NontargetGate(FPS).gated(A, "sneeze")
    with pytest.raises(InputError, match="unknown gate features"):
        NontargetGate(FPS, feature_set="spectrum")
    with pytest.raises(InputError, match="at least one of"):
        NontargetGate(FPS).fit([A] * 10, ["laugh"] * 10, [f"S{i}" for i in range(10)])
    with pytest.raises(InputError, match="expected finite front-end frames"):
        nontarget_features(np.zeros((2, D)), FPS)
