"""The capture's processing (nsa.corpus.capture) reaches the default classifier's world takes
only when asked: its odds are in the world clips' cache key and, once they are the default
(``DEFAULT_CAPTURE``), in the default classifier's, so no model trained without them is reused."""

from __future__ import annotations

import numpy as np

from nsa.corpus.capture import NO_CAPTURE, Capture
from nsa.hmm import bank_classifier
from nsa.hmm.bank_classifier import classifier_path, training_clips


def test_capture_reaches_the_world_takes_and_is_cached_apart(small_bank, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    X0, y0, g0 = training_clips(small_bank, speakers=2, n_jobs=1)
    Xn, yn, gn = training_clips(small_bank, speakers=2, n_jobs=1, capture=NO_CAPTURE)
    assert len(list(tmp_path.glob("voice-world-*.npz"))) == 3  # no capture: the shipped key, one set (the pair's, each action's)
    assert (yn, gn) == (y0, g0) and all(np.array_equal(a, b) for a, b in zip(Xn, X0))
    Xa, ya, ga = training_clips(small_bank, speakers=2, n_jobs=1, capture=Capture(p_agc=1.0))
    assert len(list(tmp_path.glob("voice-world-*.npz"))) == 2 * 3
    assert (ya, ga) == (y0, g0)
    world = 2 * 2  # 2 speakers x laugh, sneeze; the bank's takes follow, untouched
    assert not all(a.shape == b.shape and np.allclose(a, b) for a, b in zip(Xa[:world], X0[:world]))
    assert all(np.array_equal(a, b) for a, b in zip(Xa[world:], X0[world:]))


def test_the_default_capture_is_in_the_classifiers_key(small_bank, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    shipped = classifier_path(small_bank)
    monkeypatch.setattr(bank_classifier, "DEFAULT_CAPTURE", NO_CAPTURE)
    assert classifier_path(small_bank) == shipped
    monkeypatch.setattr(bank_classifier, "DEFAULT_CAPTURE", Capture(p_ns=0.5))
    ns = classifier_path(small_bank)
    monkeypatch.setattr(bank_classifier, "DEFAULT_CAPTURE", Capture(p_agc=0.5))
    assert len({shipped, ns, classifier_path(small_bank)}) == 3
