"""Training-time augmentation of the default classifier's events (nsa.hmm.bank_classifier
``augmented``; chosen by tools/cross_synth.py): every copy keeps its event's label, group and
front-end columns, each augmentation changes only what it says it changes, and on a duration
shift the time augmentation transfers where the plain recipe leans on absolute duration."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.classify import ActionClassifier
from nsa.hmm.bank_classifier import (AUGMENTATIONS, CROP, TEMPO, augmented, channel_offset, crop_tempo, event_span,
                                     spectral_rate)

FPS = 60.0
D = 13


def _event(T: int, rng: np.random.Generator) -> np.ndarray:
    """A loud event of ``T`` frames (energy 3 nats = 13 dB above the floor, so ``event_span``
    keeps it whole) with random cepstra."""
    A = rng.normal(0.0, 1.0, (T, D))
    A[:, 0] = 3.0 + 0.1 * rng.normal(size=T)
    return A


@settings(max_examples=40, deadline=None)
@given(T=st.integers(3, 600), seed=st.integers(0, 2**31 - 1))
def test_crop_tempo_keeps_columns_and_bounds_the_length(T: int, seed: int) -> None:
    A = _event(T, np.random.default_rng(seed))
    B = crop_tempo(A, np.random.default_rng(seed))
    assert B.shape[1] == D and len(B) >= 3
    # at most the whole event at the slowest tempo, at least the shortest crop at the fastest
    assert len(B) <= max(3, int(round(T / TEMPO[0])) + 1)
    assert len(B) >= min(3, T) and (T < 10 or len(B) >= int(CROP[0] * T / TEMPO[1]) - 1)
    # resampling interpolates: every value lies within the event's range, column by column
    assert np.all(B >= A.min(0) - 1e-9) and np.all(B <= A.max(0) + 1e-9)


@settings(max_examples=25, deadline=None)
@given(T=st.integers(3, 300), seed=st.integers(0, 2**31 - 1))
def test_spectral_and_channel_leave_the_energy_alone(T: int, seed: int) -> None:
    A = _event(T, np.random.default_rng(seed))
    for f in (spectral_rate, channel_offset):
        B = f(A, np.random.default_rng(seed))
        assert B.shape == A.shape and np.array_equal(B[:, 0], A[:, 0])
    C = channel_offset(A, np.random.default_rng(seed))
    offset = C[:, 1:] - A[:, 1:]
    assert np.allclose(offset, offset[0])  # one colouring for the whole event: deltas unchanged


def test_spectral_rate_changes_how_fast_the_cepstra_move(rng) -> None:
    A = _event(400, rng)
    rates = []
    for s in range(40):
        B = spectral_rate(A, np.random.default_rng(s))
        rates.append(np.abs(np.diff(B[:, 1:], axis=0)).mean() / np.abs(np.diff(A[:, 1:], axis=0)).mean())
    rates_a = np.array(rates)
    # both directions occur: smoothed (slower) and jittered (faster)
    assert (rates_a < 0.8).any() and (rates_a > 1.05).any()


def test_augmented_keeps_labels_groups_and_originals(rng) -> None:
    X = [_event(int(n), rng) for n in rng.integers(20, 200, 6)]
    y = ["laugh", "cry", "sneeze", "yawn", "laugh", "cry"]
    g = ["W001", "W001", "W002", "W002", "P01", "P01"]
    Xa, ya, ga = augmented(X, y, g, AUGMENTATIONS, copies=3, seed=7)
    assert len(Xa) == len(ya) == len(ga) == 4 * len(X)
    assert ya == y * 4 and ga == g * 4
    assert all(a is b for a, b in zip(Xa[:6], X))  # the originals first, untouched
    assert all(B.shape[1] == D and len(B) >= 3 for B in Xa)
    Xb, _, _ = augmented(X, y, g, AUGMENTATIONS, copies=3, seed=7)
    assert all(np.array_equal(a, b) for a, b in zip(Xa, Xb))  # seeded
    assert augmented(X, y, g, (), copies=3)[0] == X
    with pytest.raises(ValueError, match="unknown augmentations"):
        augmented(X, y, g, ("reverse",))


def _toy(action: str, seconds: float, rng: np.random.Generator) -> np.ndarray:
    """A two-action toy whose real cue is weak and in the envelope: a ``laugh`` is a rise and
    fall with dips of 0.4 nats at 4-5 /s, a ``yawn`` the same rise and fall without; energy
    noise 0.3 nats, random cepstra, quiet frames either side."""
    T = int(seconds * FPS)
    t = np.arange(T) / FPS
    env = 3.0 * np.clip(np.sin(np.pi * t / t[-1]), 0.0, None) ** 0.3
    if action == "laugh":
        env = env - 0.4 * (np.sin(2 * np.pi * rng.uniform(4, 5) * t) > 0)
    A = rng.normal(0.0, 1.0, (T + 40, D))
    A[:, 0] = np.r_[np.zeros(20), env, np.zeros(20)] + 0.3 * rng.normal(size=T + 40)
    return event_span(A)


def test_time_augmentation_transfers_across_a_duration_shift(seed) -> None:
    """Trained where laughs are long (3-4.5 s) and yawns short (1.2-2 s), tested where both are
    1.2-3.5 s (trimmed laughs, longer yawns): with crops and tempo changes the classifier leans
    less on absolute duration, so it transfers better, on each of three draws."""
    def clips(rng: np.random.Generator, laugh_s: tuple[float, float], yawn_s: tuple[float, float],
              n: int = 30) -> tuple[list[np.ndarray], list[str], list[str]]:
        X, y, g = [], [], []
        for i in range(n):
            X += [_toy("laugh", rng.uniform(*laugh_s), rng), _toy("yawn", rng.uniform(*yawn_s), rng)]
            y += ["laugh", "yawn"]
            g += [f"S{i}", f"S{i}"]
        return X, y, g

    gains = []
    for s in (seed, seed + 1, seed + 2):
        rng = np.random.default_rng(s)
        X, y, g = clips(rng, (3.0, 4.5), (1.2, 2.0))
        Xt, yt, _ = clips(rng, (1.2, 3.5), (1.2, 3.5))
        acc = []
        for kinds in ((), ("time",)):
            Xa, ya, ga = augmented(X, y, g, kinds, copies=3, seed=0)
            clf = ActionClassifier(fps=FPS, max_false_reject=0.0, calibrate=False).fit(Xa, ya, ga)
            acc.append(float(np.mean([clf.predict(A)[0] == lab for A, lab in zip(Xt, yt)])))
        print(f"[seed {s}] duration shift: plain {acc[0]:.3f}, time-augmented {acc[1]:.3f}")
        gains.append(acc[1] - acc[0])
    assert min(gains) >= 0.0 and np.mean(gains) >= 0.04


def test_an_augmented_default_is_shrunk_as_its_originals_ask(small_bank, tmp_path, monkeypatch) -> None:
    """``train_bank_classifier(augment=...)`` trains on the originals and their copies, with the
    LDA's shrinkage of the originals alone (copies are not independent samples: counted as such,
    Ledoit-Wolf shrinks less); the plain default keeps scikit-learn's "auto"."""
    from nsa.hmm.bank_classifier import original_shrinkage, train_bank_classifier, training_clips

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    X, y, _ = training_clips(small_bank, speakers=3, n_jobs=1)
    plain = train_bank_classifier(small_bank, speakers=3, n_jobs=1)
    aug = train_bank_classifier(small_bank, speakers=3, n_jobs=1, augment=("time", "channel"), copies=2)
    assert plain is not None and aug is not None
    assert plain.shrinkage == "auto" and plain.n_train_ == len(X)
    assert aug.n_train_ == 3 * len(X)
    s = original_shrinkage(X, y, small_bank.fps)
    assert aug.shrinkage == pytest.approx(s) and 0.0 < s <= 1.0
    Xa, ya, _ = augmented(X, y, ["g"] * len(X), ("time", "channel"), 2, 0)
    assert original_shrinkage(Xa, ya, small_bank.fps) < s  # what "auto" would have used


def test_cross_synth_feature_groups_name_the_right_columns(rng) -> None:
    """The proxy benchmark's ablations drop what they say: changing only the cepstra's mean
    moves only (and all of) the ``voice`` means; changing only the event's length moves the
    ``abs_duration`` columns; the groups are disjoint and inside the vector."""
    from nsa.classify_features import clip_features
    from tools.cross_synth import feature_groups

    groups = feature_groups(D)
    A = _event(200, rng)
    f = clip_features(A, FPS)
    allcols = np.concatenate(list(groups.values()))
    assert len(set(allcols.tolist())) == len(allcols) and allcols.max() < len(f)
    B = A.copy()
    B[:, 1:] += 5.0  # a constant colouring: only level-type cepstral statistics move
    moved = np.flatnonzero(~np.isclose(clip_features(B, FPS), f))
    assert set(groups["voice"].tolist()) <= set(moved.tolist())
    assert not set(groups["dynamics"].tolist()) & set(moved.tolist())
    C = np.concatenate([A, A])  # twice as long
    longer = np.flatnonzero(~np.isclose(clip_features(C, FPS), f))
    assert set(groups["abs_duration"].tolist()) <= set(longer.tolist())


def test_cross_synth_spectral_shift_scales_the_fast_change(rng) -> None:
    """S3's shift: the frame-to-frame change of the cepstra scales by about ``k``, the energy
    and the slow trajectory stay."""
    from tools.cross_synth import scale_fast

    A = _event(300, rng)
    base = np.abs(np.diff(A[:, 1:], axis=0)).mean()
    for k in (0.6, 1.6):
        B = scale_fast(A, k)
        assert np.array_equal(B[:, 0], A[:, 0])
        ratio = np.abs(np.diff(B[:, 1:], axis=0)).mean() / base
        assert abs(ratio - k) < 0.15 * k
    assert np.allclose(scale_fast(A, 1.0), A)
