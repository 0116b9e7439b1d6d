"""The action classifier's speaker-disjoint cross-validation on real recordings."""

from __future__ import annotations

import json

from nsa.research.classifier_cv import cross_validate


def test_speaker_disjoint_cv_on_real_nonverbal(shared_data) -> None:
    """Real phone recordings, no speaker in both train and test: well above the majority class
    (0.42) and above chance for every class; the temperature fitted on each training fold's inner
    folds lowers the held-out fold's expected calibration error."""
    r = cross_validate(shared_data / "nonverbal", n_folds=5, seed=0)
    print("[cv]", json.dumps({k: r[k] for k in ("accuracy", "balanced_accuracy", "per_class")}))
    assert r["accuracy"] >= 0.65 > r["majority_baseline"] + 0.15
    assert min(r["per_class"].values()) >= 0.35
    assert r["n_speakers"] > 50
    cal = r["calibration"]
    print("[calibration]", cal["ece_uncalibrated"], cal["ece_calibrated"], cal["temperature_per_fold"])
    assert cal["ece_calibrated"] < cal["ece_uncalibrated"]
    assert sum(b["n"] for b in cal["reliability_calibrated"]) == r["n_clips"]
