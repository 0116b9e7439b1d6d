"""The gates' per-process feature memo (``SpeechGate.fit_features``): a speech gate, a prefix gate and a
cough-and-sigh kind gate fitted with the memo (empty, then full) have the same coefficients, limits and
decisions, bit for bit, as ones fitted computing every event's features afresh; a second fit on the same
events computes no features; gates of other features (a kind gate's feature set, another frame rate) do
not share entries."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

import nsa.speech_gate as sg
from nsa.nontarget_gate import KindGate
from nsa.speech_gate import PrefixGate, SpeechGate

from tests.nsa.test_speech_gate import _event, _toy_set


def _afresh(self: SpeechGate, X: list[np.ndarray]) -> np.ndarray:
    return np.stack([self.features(A) for A in X])


@pytest.fixture
def counted(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The number of ``features`` calls of every gate class, the memo emptied first."""
    monkeypatch.setattr(sg, "_FEATURE_MEMO", {})
    calls = [0]
    for cls in (SpeechGate, KindGate):
        def wrapped(self: SpeechGate, A: np.ndarray, _f: Callable[..., np.ndarray] = cls.features) -> np.ndarray:
            calls[0] += 1
            return _f(self, A)
        monkeypatch.setattr(cls, "features", wrapped)
    return calls


def _same(a: SpeechGate, b: SpeechGate) -> None:
    for k in ("mean_", "scale_", "coef_"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert (a.intercept_, a.limit_, getattr(a, "limits_", None)) == (b.intercept_, b.limit_, getattr(b, "limits_", None))


def test_memo_fits_the_same_gates_bit_for_bit_and_computes_each_event_once(
        rng: np.random.Generator, counted: list[int], monkeypatch: pytest.MonkeyPatch) -> None:
    X, y, g = _toy_set(rng, 6)
    X = [A.astype(np.float32) if i % 3 == 0 else A for i, A in enumerate(X)]  # the world cache's frames are float32
    fresh = [_event(rng, bool(i % 2)) for i in range(30)]
    strata = [f"a{i % 3}" for i in range(len(X))]

    def fits() -> tuple[SpeechGate, SpeechGate, PrefixGate]:
        return (SpeechGate(60.0, alpha=0.05).fit(X, y, g),
                KindGate(60.0, 0.05, "clip+speech").fit(X, y, g, strata=strata),
                PrefixGate(60.0, alpha=0.05, prefixes_s=(0.6,), min_nuclei=1).fit(X, y, g))

    with monkeypatch.context() as m:
        m.setattr(SpeechGate, "fit_features", _afresh)
        plain = fits()
    n_plain = counted[0]
    assert not sg._FEATURE_MEMO
    first = fits()
    assert counted[0] == 2 * n_plain  # an empty memo computes every event once per gate
    second = fits()
    assert counted[0] == 2 * n_plain  # a full one none
    for p, a, b in zip(plain, first, second):
        gates = zip(p.gates_, a.gates_, b.gates_) if isinstance(p, PrefixGate) else [(p, a, b)]
        for gp, ga, gb in gates:
            _same(gp, ga)
            _same(gp, gb)
    for A in fresh:
        assert plain[0].score(A) == second[0].score(A) and plain[0].is_speech(A) == second[0].is_speech(A)
        assert plain[1].score(A) == second[1].score(A)
        assert plain[2].gated_at(A) == second[2].gated_at(A)


def test_gates_of_other_features_share_no_entries(rng: np.random.Generator, counted: list[int]) -> None:
    X = [_event(rng, True) for _ in range(4)]
    clip = KindGate(60.0, feature_set="clip").fit_features(X)
    both = KindGate(60.0, feature_set="clip+speech").fit_features(X)
    slow = SpeechGate(30.0).fit_features(X)
    fast = SpeechGate(60.0).fit_features(X)
    assert counted[0] == 16 and clip.shape[1] < both.shape[1]
    assert not np.array_equal(slow, fast)
    again = SpeechGate(60.0).fit_features(X)
    again[:] = 0.0  # the stacked copy, not the memo's entries
    assert counted[0] == 16 and np.array_equal(SpeechGate(60.0).fit_features(X), fast)
