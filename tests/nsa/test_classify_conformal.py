"""The classifier's conformal open-set calibration (``calibration="conformal"``, session 21):
one split-conformal limit on the max of the checks' ranks, over class-normalised scores pooled
across classes, holds its nominal false-rejection rate on fresh draws of Gaussian classes of
10-25 points each, where a per-class quantile (session 20's structure check) and per-check
budgets do not; a far-away event is rejected; the file round-trips; bad input is a one-line error."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st

from nsa.classify import ActionClassifier, class_normalised, conformal_limit, confidence_score, robust_location_scale
from nsa.errors import InputError, ModelFileError
from nsa.features import mfcc
from nsa.io.arrayfile import load_arrays, save_arrays
from tests.nsa.test_classify_structure import FPS, SR, _event, _structured_set

REPS, FRESH = 40, 100   # calibrations per example, fresh draws per class and calibration


def _gauss(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = X.shape[1]
    C = np.cov(X.T).reshape(d, d)
    return X.mean(0), np.linalg.inv(C + 0.1 * np.trace(C) / d * np.eye(d))


def _maha(X: np.ndarray, mu: np.ndarray, P: np.ndarray) -> np.ndarray:
    R = X - mu
    return np.einsum("ij,jk,ik->i", R, P, R) / X.shape[1]


def _rates(rng: np.random.Generator, sizes: tuple[int, ...], d: int, alpha: float) -> tuple[float, float, float]:
    """One calibration and its fresh draws: the false-rejection rates of (the pooled conformal
    limit on two checks, the per-class quantile of one check (session 20), a per-class quantile
    per check at alpha each). Per class its own Gaussian (mean, covariance, scale); check 1 its
    Mahalanobis distance, the calibration points' leave-one-out as the inner folds give them,
    check 2 a score of other units per class (a gamma)."""
    cal_s, cal_t, cal_c, fresh = [], [], [], []
    single, both = [], []
    for c, n in enumerate(sizes):
        A = rng.normal(size=(d, d)) * rng.uniform(0.3, 3.0)
        mu = rng.normal(size=d) * 5
        X = rng.normal(size=(n, d)) @ A + mu
        s = np.array([_maha(X[i:i + 1], *_gauss(np.delete(X, i, 0)))[0] for i in range(n)])
        t = rng.gamma(2.0 + c, 1.0 + c, size=n)
        fs = _maha(rng.normal(size=(FRESH, d)) @ A + mu, *_gauss(X))
        ft = rng.gamma(2.0 + c, 1.0 + c, size=FRESH)
        cal_s.append(s), cal_t.append(t), fresh.append((c, fs, ft))
        cal_c += [c] * n
        single.append(np.mean(fs > np.quantile(s, 1 - alpha)))
        both.append(np.mean((fs > np.quantile(s, 1 - alpha)) | (ft > np.quantile(t, 1 - alpha))))
    s, s_norm = class_normalised(np.concatenate(cal_s), np.array(cal_c))
    t, t_norm = class_normalised(np.concatenate(cal_t), np.array(cal_c))
    (ms, ss), (mt, st_) = robust_location_scale(np.log(s)), robust_location_scale(np.log(t))
    limit = conformal_limit(np.maximum((np.log(s) - ms) / ss, (np.log(t) - mt) / st_), alpha)
    conf = [np.mean(np.maximum((np.log(fs / s_norm[c]) - ms) / ss, (np.log(ft / t_norm[c]) - mt) / st_) > limit)
            for c, fs, ft in fresh]
    return float(np.mean(conf)), float(np.mean(single)), float(np.mean(both))


def _tolerance(alpha: float, n_pool: int, n_classes: int) -> float:
    """Three binomial standard errors of a rate averaged over ``REPS`` calibrations: the
    calibration's own spread (a conformal rate is Beta-distributed with variance about
    alpha(1 - alpha)/(n + 2)) and the fresh draws'."""
    return 3 * np.sqrt(alpha * (1 - alpha) / REPS * (1 / (n_pool + 2) + 1 / (n_classes * FRESH)))


# no shrinking: an example is 40 calibrations, and a failing one is printed with its seed
@settings(max_examples=12, deadline=None, derandomize=True, phases=(Phase.explicit, Phase.generate))
@given(sizes=st.lists(st.integers(10, 25), min_size=2, max_size=5), d=st.integers(2, 8),
       alpha=st.sampled_from([0.05, 0.1, 0.2]), seed=st.integers(0, 2**31 - 1))
def test_conformal_limit_holds_the_nominal_false_rejection_on_small_gaussian_classes(sizes, d, alpha, seed) -> None:
    rng = np.random.default_rng(seed)
    rates = np.array([_rates(rng, tuple(sizes), d, alpha) for _ in range(REPS)]).mean(0)
    tol = _tolerance(alpha, sum(sizes), len(sizes))
    print(f"[conformal] seed {seed}, sizes {sizes}, d {d}, alpha {alpha}: conformal {rates[0]:.3f}, "
          f"per-class quantile {rates[1]:.3f}, per check {rates[2]:.3f} (tolerance {tol:.3f})")
    assert rates[0] <= alpha + tol
    # not held by rejecting nothing: at least half of what exchangeable scores would give
    assert rates[0] >= 0.5 * (alpha - 1 / (sum(sizes) + 1)) - tol


def test_per_class_quantiles_exceed_the_budget_where_the_conformal_limit_does_not(seed) -> None:
    """Classes of 10-14 points at alpha 0.1, as session 20's structure check had 10-23 clips per
    action: its per-class ``np.quantile`` rejects well above 10 % (about 17 % at 10 points) and
    two such checks about twice that; the pooled conformal limit on both stays within the budget."""
    rng = np.random.default_rng(seed)
    sizes, alpha = (10, 12, 14, 11), 0.1
    rates = np.array([_rates(rng, sizes, 4, alpha) for _ in range(REPS)]).mean(0)
    tol = _tolerance(alpha, sum(sizes), len(sizes))
    print(f"[conformal] seed {seed}: conformal {rates[0]:.3f}, per-class quantile {rates[1]:.3f}, "
          f"per check {rates[2]:.3f}, budget {alpha} + {tol:.3f}")
    assert rates[0] <= alpha + tol
    assert rates[1] > alpha + tol and rates[2] > rates[1] + tol


def test_conformal_limit_is_the_finite_sample_order_statistic() -> None:
    s = np.arange(1.0, 20.0)                       # 19 scores: ceil(20 * 0.9) = 18th smallest
    assert conformal_limit(s, 0.1) == 18.0
    assert conformal_limit(s, 0.04) == np.inf      # ceil(20 * 0.96) = 20 > 19: nothing may be rejected
    assert conformal_limit(np.array([1.0, np.inf]), 0.4) == np.inf
    assert robust_location_scale(np.array([1.0, 2.0, 3.0, 4.0, 5.0])) == pytest.approx((3.0, 2.0 / 1.349))
    assert robust_location_scale(np.full(5, 2.0)) == (2.0, 1.0)
    assert confidence_score(0.5) == pytest.approx(0.0) and confidence_score(0.9) < confidence_score(0.6)
    normed, norm = class_normalised(np.array([1.0, 2.0, 3.0, 10.0, 20.0, 30.0]), np.array([0, 0, 0, 1, 1, 1]))
    assert norm == {0: 2.0, 1: 20.0}     # a new score is divided by its class's median
    np.testing.assert_allclose(normed, [1 / 2.5, 2 / 2, 3 / 1.5, 10 / 25, 20 / 20, 30 / 15])  # the others' median


def test_the_conformal_classifier_keeps_targets_rejects_a_far_event_and_round_trips(tmp_path, rng) -> None:
    X, y, g = _structured_set(rng, 14)
    clf = ActionClassifier(fps=FPS, sr=SR, calibration="conformal", max_false_reject=0.1,
                           structure_score=True).fit(X, y, g)
    assert clf.reject_below_ == 0.0 and clf.reject_distance_ == 0.0 and np.isfinite(clf.c_limit_)
    assert clf.c_location_.shape == clf.c_scale_.shape == (3,)
    Xh, yh, _ = _structured_set(np.random.default_rng(99), 10)
    kept = [clf.predict(a)[0] == lab for a, lab in zip(Xh, yh)]
    hum = np.sin(2 * np.pi * 220 * np.arange(int(1.5 * SR)) / SR).astype(np.float32) * 0.3
    far = mfcc(hum, SR, FPS)                      # a steady tone: no release, no tail, far from both
    odd = mfcc(_event(rng, bursts=2, tail_s=0.15, gap_s=0.9), SR, FPS)
    print(f"[conformal classifier] limit {clf.c_limit_:.3f}, held-out kept {np.mean(kept):.2f}, "
          f"far {clf.predict(far)}, odd {clf.predict(odd)}")
    assert np.mean(kept) >= 0.75
    assert clf.predict(far)[0] == "other"
    back = ActionClassifier.load(clf.save(tmp_path / "c.npz"))
    assert back.calibration == "conformal" and back.c_limit_ == clf.c_limit_
    for a in [*Xh, far, odd]:
        assert back.predict(a) == clf.predict(a)
    meta, arr = load_arrays(tmp_path / "c.npz", "nsa-action-classifier", 2)
    meta = {k: v for k, v in meta.items() if k not in ("arrays", "digest", "format", "format_version")}
    save_arrays(tmp_path / "bad.npz", "nsa-action-classifier", 2, dict(arr), {**meta, "conformal_scale": [1.0, 0.0, 1.0]})
    with pytest.raises(ModelFileError, match="conformal_scale") as e:
        ActionClassifier.load(tmp_path / "bad.npz")
    assert "\n" not in str(e.value)
    # a budget below 1/(n + 1): no check may reject, the limit is +inf and survives the file
    tiny = ActionClassifier(fps=FPS, sr=SR, calibration="conformal", max_false_reject=0.01).fit(X, y, g)
    assert tiny.c_limit_ == np.inf and ActionClassifier.load(tiny.save(tmp_path / "t.npz")).c_limit_ == np.inf


def test_conformal_bad_input_is_a_one_line_error() -> None:
    cases = [(lambda: ActionClassifier(calibration="bayes"), "calibration"),
             (lambda: ActionClassifier(calibration="conformal", max_false_reject=0.0), "max_false_reject"),
             (lambda: ActionClassifier(calibration="conformal", structure_check=0.1), "structure_check"),
             (lambda: ActionClassifier(structure_score=True), "structure_score"),
             (lambda: conformal_limit(np.array([1.0, np.nan]), 0.1), "NaN"),
             (lambda: conformal_limit(np.array([]), 0.1), "NaN"),
             (lambda: conformal_limit(np.array([1.0]), 1.0), "alpha")]
    for make, word in cases:
        with pytest.raises(InputError, match=word) as e:
            make()
        assert "\n" not in str(e.value)
