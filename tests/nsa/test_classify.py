"""The action classifier: it separates two acoustically distinct classes, its file (one artefact
file, nsa.io.arrayfile) round-trips exactly and refuses a tampered or foreign file, bad input is a
clear error."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.classify import ActionClassifier, clip_features, scan_folder
from nsa.errors import InputError, ModelFileError
from nsa.features import mfcc
from nsa.io.arrayfile import load_arrays, save_arrays

SR, FPS = 48000, 60


def _clip(rng: np.random.Generator, kind: str) -> np.ndarray:
    """0.3 s of noise either side of a pulsed tone (5 Hz, a laugh's rhythm) or a smooth hiss."""
    n = int(0.8 * SR)
    t = np.arange(n) / SR
    if kind == "laugh":
        x = np.sin(2 * np.pi * rng.uniform(180, 260) * t) * (np.sin(2 * np.pi * 5 * t) > 0.3)
    else:
        x = 0.5 * rng.standard_normal(n) * np.hanning(n)
    pad = np.zeros(int(0.3 * SR))
    sig = np.concatenate([pad, 0.3 * x, pad])
    return (sig + rng.normal(0, 1e-3, len(sig))).astype(np.float32)


def _toy_clips(rng: np.random.Generator, n: int = 6) -> tuple[list[np.ndarray], list[str]]:
    X, y = [], []
    for _ in range(n):
        for label in ("laugh", "sneeze"):
            X.append(mfcc(_clip(rng, label), SR, FPS))
            y.append(label)
    return X, y


def test_classifier_separates_and_its_file_round_trips(tmp_path, rng) -> None:
    X, y = _toy_clips(rng)
    clf = ActionClassifier().fit(X, y)
    assert all(clf.predict(a)[0] == lab for a, lab in zip(X, y))
    path = clf.save(tmp_path / "det.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["det.npz"]   # one file, no sidecar
    back = ActionClassifier.load(path)
    assert back.classes_ == clf.classes_ and back.features == clf.features
    for a in X:
        np.testing.assert_allclose(back.log_proba(a), clf.log_proba(a), rtol=1e-12)


def test_classifier_file_tampering_is_detected(tmp_path, rng) -> None:
    X, y = _toy_clips(rng, n=3)
    path = ActionClassifier().fit(X, y).save(tmp_path / "det.npz")
    meta, arrays = load_arrays(path, "nsa-action-classifier", 2)
    with np.load(path) as z:                      # change the numbers, keep the record
        raw = dict(z)
    raw["coef"] = raw["coef"] * 2
    np.savez(tmp_path / "tampered.npz", **raw)
    with pytest.raises(ModelFileError, match="coef"):
        ActionClassifier.load(tmp_path / "tampered.npz")
    # a self-consistent file of another version or kind is refused by name
    record = {k: v for k, v in meta.items() if k not in ("format", "format_version", "arrays", "digest")}
    save_arrays(tmp_path / "v1.npz", "nsa-action-classifier", 1, arrays, record)
    with pytest.raises(ModelFileError, match="format_version"):
        ActionClassifier.load(tmp_path / "v1.npz")
    save_arrays(tmp_path / "other.npz", "nsa-retarget", 2, arrays, record)
    with pytest.raises(ModelFileError, match="nsa-action-classifier"):
        ActionClassifier.load(tmp_path / "other.npz")
    # a shape that cannot be this classifier
    save_arrays(tmp_path / "shape.npz", "nsa-action-classifier", 2,
                {**arrays, "coef": arrays["coef"][:, :-1]}, record)
    with pytest.raises(ModelFileError, match="coef shape"):
        ActionClassifier.load(tmp_path / "shape.npz")
    with pytest.raises(ModelFileError, match="nsa detect train"):
        ActionClassifier.load(tmp_path / "nothing.npz")
    np.savez(tmp_path / "old.npz", **arrays)              # format 1: arrays + a JSON sidecar
    (tmp_path / "old.json").write_text('{"format": "nsa-action-classifier", "format_version": 1}')
    with pytest.raises(ModelFileError, match="format 1.*retrain"):
        ActionClassifier.load(tmp_path / "old.npz")


def test_classifier_bad_input(rng) -> None:
    X, y = _toy_clips(rng, n=2)
    with pytest.raises(InputError, match="unknown labels"):
        ActionClassifier().fit(X, ["giggle"] * len(X))
    with pytest.raises(InputError, match="two classes"):
        ActionClassifier().fit(X, ["laugh"] * len(X))
    with pytest.raises(InputError, match="clips but"):
        ActionClassifier().fit(X, y[:-1])
    with pytest.raises(InputError, match="shape"):
        clip_features(np.zeros((2, 13)))
    with pytest.raises(InputError, match="not fitted"):
        ActionClassifier().log_proba(X[0])


def test_scan_folder_errors(tmp_path) -> None:
    with pytest.raises(InputError, match="not a folder"):
        scan_folder(tmp_path / "missing")
    (tmp_path / "laugh").mkdir()
    with pytest.raises(InputError, match="no audio clips"):
        scan_folder(tmp_path)
