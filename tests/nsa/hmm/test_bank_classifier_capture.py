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


def test_crops_reach_the_training_clips_only_when_asked_and_are_cached_apart(small_bank, tmp_path,
                                                                              monkeypatch) -> None:
    from nsa.corpus.crops import CROP_VARIANTS

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    X0, y0, g0 = training_clips(small_bank, speakers=2, n_jobs=1)
    assert not list(tmp_path.glob("voice-world-crops-*.npz"))
    Xc, yc, gc = training_clips(small_bank, speakers=2, n_jobs=1, crops=CROP_VARIANTS["v1"])
    assert len(list(tmp_path.glob("voice-world-crops-*.npz"))) == 1
    world = 2 * 2  # 2 speakers x laugh, sneeze, whole, then their crops, then the bank's takes
    n_cut = len(Xc) - len(X0)
    assert 0 < n_cut <= 2 * world
    assert all(np.array_equal(a, b) for a, b in zip(Xc[:world], X0[:world]))
    assert all(np.array_equal(a, b) for a, b in zip(Xc[world + n_cut:], X0[world:]))
    assert set(zip(yc[world:world + n_cut], gc[world:world + n_cut])) <= set(zip(y0[:world], g0[:world]))
    shorter = [len(A) < len(next(B for B, la, gw in zip(X0[:world], y0, g0) if la == lab and gw == g)) - 3
               for A, lab, g in zip(Xc[world:world + n_cut], yc[world:world + n_cut], gc[world:world + n_cut])]
    assert sum(shorter) >= n_cut // 2  # cut clips: most events shorter than the whole take's


def test_the_default_crops_are_in_the_classifiers_key(small_bank, tmp_path, monkeypatch) -> None:
    from nsa.corpus.crops import CROP_VARIANTS

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    shipped = classifier_path(small_bank)
    monkeypatch.setattr(bank_classifier, "DEFAULT_CROPS", CROP_VARIANTS["none"])
    assert classifier_path(small_bank) == shipped
    monkeypatch.setattr(bank_classifier, "DEFAULT_CROPS", CROP_VARIANTS["v1"])
    v1 = classifier_path(small_bank)
    monkeypatch.setattr(bank_classifier, "DEFAULT_CROPS", CROP_VARIANTS["v2"])
    assert len({shipped, v1, classifier_path(small_bank)}) == 3
