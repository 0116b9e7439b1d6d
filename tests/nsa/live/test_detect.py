"""Event detection (hysteresis, onset error) on synthetic streams; the action classifier's
file format, bad input, and speaker-disjoint accuracy on real recordings."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from nsa.detect import (ActionClassifier, EventDetector, clip_features, cross_validate, detect_events,
                        fuse, scan_folder)
from nsa.errors import InputError, ModelFileError
from nsa.features import mfcc
from nsa.live.streams import match_events, mixed_stream

SR, FPS = 48000, 60


def _energy(x: np.ndarray) -> np.ndarray:
    return mfcc(x, SR, FPS)[:, 0]


def _in_noise(rng: np.random.Generator, x: np.ndarray, lead_s: float, tail_s: float) -> np.ndarray:
    sig = rng.normal(0, 1e-3, int((lead_s + tail_s) * SR) + len(x)).astype(np.float32)
    a = int(lead_s * SR)
    sig[a:a + len(x)] += x
    return sig


def test_one_event_per_laugh_and_onset_error(rng, make_bursts) -> None:
    """Eight 'ha' bursts with 150 ms gaps: one event with hysteresis, many without."""
    laugh = make_bursts(rng, n_bursts=8, on_s=0.1, off_s=0.15)
    sig = _in_noise(rng, laugh, 1.0, 2.0)
    e = _energy(sig)
    events = detect_events(e, EventDetector(fps=FPS))
    assert len(events) == 1, events
    onset_s = events[0].onset / FPS
    assert abs(onset_s - 1.0) < 0.05, f"onset {onset_s:.3f} s, true 1.000 s"
    end_true = 1.0 + len(laugh) / SR - 0.15
    assert abs(events[0].offset / FPS - end_true) < 0.1
    # Without the hangover (an event ends at the first quiet frame) the same laugh splits.
    chatty = detect_events(e, EventDetector(fps=FPS, hangover_s=0.01, min_event_s=0.02))
    assert len(chatty) >= 6


@settings(derandomize=True, max_examples=12, deadline=None)
@given(gap=st.floats(0.05, 0.6), n=st.integers(2, 8), lead=st.floats(0.5, 1.5))
def test_bursts_closer_than_the_hangover_merge(make_bursts, gap: float, n: int, lead: float) -> None:
    """Any gap shorter than the hangover (1 s) keeps the bursts one event, onset on time."""
    rng = np.random.default_rng(7)
    sig = _in_noise(rng, make_bursts(rng, n, 0.1, gap), lead, 1.5)
    events = detect_events(_energy(sig))
    assert len(events) == 1
    assert abs(events[0].onset / FPS - lead) < 0.05


def test_silence_gives_no_event(rng) -> None:
    sig = rng.normal(0, 1e-3, 5 * SR).astype(np.float32)
    assert detect_events(_energy(sig)) == []


def test_two_clips_apart_are_two_events(rng, make_bursts) -> None:
    a = make_bursts(rng, 4, 0.1, 0.15)
    sig = np.concatenate([_in_noise(rng, a, 1.0, 0.0), _in_noise(rng, a, 2.5, 1.5)])
    events = detect_events(_energy(sig))
    assert len(events) == 2
    true = [1.0, 1.0 + len(a) / SR + 2.5]
    assert np.allclose([ev.onset / FPS for ev in events], true, atol=0.05)


def test_detector_options_checked() -> None:
    with pytest.raises(InputError, match="on_db > off_db"):
        EventDetector(on_db=5, off_db=6)


def test_corpus_clips_in_a_stream_are_found(rng, corpus_clips) -> None:
    """Corpus laughs and sneezes mixed with babble and silence: every clip detected, onset
    error small, and the soak scorer counts what it should."""
    clips = [("laugh", corpus_clips["laugh"]), ("sneeze", corpus_clips["sneeze"])]
    sig, placed = mixed_stream(clips, SR, rng, total_s=40.0, speech_fraction=0.3)
    events = detect_events(_energy(sig))
    score = match_events(placed, [e.onset / FPS for e in events], [e.offset / FPS for e in events])
    print("[stream]", json.dumps(score))
    for lab in ("laugh", "sneeze"):
        d = score["per_label"].get(lab)
        if d:
            assert d["detected"] == d["placed"], score
    assert score["onset_error_ms"]["median"] < 60.0, score


# --- classifier -------------------------------------------------------------------------------
def _toy_clips(rng: np.random.Generator, make_bursts, n: int = 6):
    """Two acoustically distinct classes: pulsed 'laughs' and long noisy 'sneezes'."""
    X, y = [], []
    for _ in range(n):
        X.append(mfcc(_in_noise(rng, make_bursts(rng, 6, 0.1, 0.12), 0.3, 0.3), SR, FPS))
        y.append("laugh")
        hiss = (0.2 * rng.standard_normal(int(0.8 * SR)) * np.hanning(int(0.8 * SR))).astype(np.float32)
        X.append(mfcc(_in_noise(rng, hiss, 0.3, 0.3), SR, FPS))
        y.append("sneeze")
    return X, y


def test_classifier_save_load_roundtrip(tmp_path, rng, make_bursts) -> None:
    X, y = _toy_clips(rng, make_bursts)
    clf = ActionClassifier().fit(X, y)
    assert all(clf.predict(a)[0] == lab for a, lab in zip(X, y))
    path = clf.save(tmp_path / "det.npz")
    back = ActionClassifier.load(path)
    for a in X:
        np.testing.assert_allclose(back.log_proba(a), clf.log_proba(a), rtol=1e-12)
    with np.load(path, allow_pickle=False) as z:     # plain arrays, no pickle
        assert set(z.files) == {"mean", "scale", "coef", "intercept"}


def test_classifier_file_tampering_is_detected(tmp_path, rng, make_bursts) -> None:
    X, y = _toy_clips(rng, make_bursts, n=3)
    path = ActionClassifier().fit(X, y).save(tmp_path / "det.npz")
    meta = json.loads(path.with_suffix(".json").read_text())
    meta["format_version"] = 99
    path.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(ModelFileError, match="format_version"):
        ActionClassifier.load(path)
    meta["format_version"] = 1
    path.with_suffix(".json").write_text(json.dumps(meta))
    ActionClassifier.load(path)
    with np.load(path) as z:
        arrays = dict(z)
    arrays["coef"] = arrays["coef"] * 2
    np.savez(path, **arrays)
    with pytest.raises(ModelFileError, match="hash"):
        ActionClassifier.load(path)
    with pytest.raises(ModelFileError, match="missing"):
        ActionClassifier.load(tmp_path / "nothing.npz")


def test_classifier_bad_input(rng, make_bursts) -> None:
    X, y = _toy_clips(rng, make_bursts, n=2)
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


def test_fuse_weight_zero_is_classifier_and_bank_can_overrule() -> None:
    classes = ["laugh", "sneeze", "other"]
    lp = np.log(np.array([0.6, 0.3, 0.1]))
    np.testing.assert_allclose(fuse(classes, lp, {"laugh": -100.0, "sneeze": -10.0}, 10, weight=0.0), lp)
    f = fuse(classes, lp, {"laugh": -100.0, "sneeze": -10.0}, 10, weight=1.0)
    assert np.argmax(f) == 1 and np.isclose(np.exp(f).sum(), 1.0)


def test_speaker_disjoint_cv_on_real_nonverbal(shared_data) -> None:
    """Real phone recordings, no speaker in both train and test: well above the majority class
    (0.42) and above chance for every class."""
    r = cross_validate(shared_data / "nonverbal", n_folds=5, seed=0)
    print("[cv]", json.dumps({k: r[k] for k in ("accuracy", "balanced_accuracy", "per_class")}))
    assert r["accuracy"] >= 0.65 > r["majority_baseline"] + 0.15
    assert min(r["per_class"].values()) >= 0.35
    assert r["n_speakers"] > 50
