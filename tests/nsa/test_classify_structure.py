"""The event-structure statistics (``nsa.classify_structure``) and the classifier's class-conditional
structure check: gain changes nothing, each statistic has the sign phonetics says on constructed
sounds (a release after an audible inspiration against one without, a bout of bursts against one,
a long tail against a short one), the check rejects an event unlike the action it is called and
keeps held-out targets near the calibrated rate, its file round-trips, bad input is a clear error."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nsa.classify import ActionClassifier
from nsa.classify_structure import STRUCTURE_NAMES, structure_features
from nsa.errors import InputError, ModelFileError
from nsa.features import mfcc
from nsa.io.arrayfile import load_arrays, save_arrays

SR, FPS = 16000, 60
IDX = {n: i for i, n in enumerate(STRUCTURE_NAMES)}


def _event(rng: np.random.Generator, inspiration: bool = False, bursts: int = 1, tail_s: float = 0.1,
           gap_s: float = 0.3) -> np.ndarray:
    """A noise floor, optionally 0.6 s of soft breath noise (an inspiration, ~18 dB under the
    release) and a 60 ms closure, then ``bursts`` broadband releases ``gap_s`` apart, each a 20 ms
    attack and an exponential decay of time constant ``tail_s``, then the floor again."""
    parts = [rng.normal(0, 1e-3, int(0.4 * SR))]
    if inspiration:
        n = int(0.6 * SR)
        parts += [0.04 * rng.standard_normal(n) * np.hanning(n), np.zeros(int(0.06 * SR))]
    n_b = int(gap_s * SR) if bursts > 1 else int(max(0.6, 6 * tail_s) * SR)
    t = np.arange(n_b) / SR
    env = np.minimum(t / 0.02, 1.0) * np.exp(-np.maximum(t - 0.02, 0) / tail_s)
    for _ in range(bursts):
        parts.append(0.5 * rng.standard_normal(n_b) * env)
    parts.append(np.zeros(int(0.4 * SR)))
    x = np.concatenate(parts)
    return (x + rng.normal(0, 1e-3, len(x))).astype(np.float32)


def _s(x: np.ndarray) -> np.ndarray:
    return structure_features(mfcc(x, SR, FPS), FPS)


@settings(max_examples=40, deadline=None)
@given(A=arrays(np.float64, st.tuples(st.integers(3, 200), st.integers(2, 14)),
                elements=st.floats(-20, 20, allow_nan=False)),
       gain=st.floats(-30, 30, allow_nan=False))
def test_a_gain_changes_no_statistic(A: np.ndarray, gain: float) -> None:
    """Column 0 is log energy: a gain adds a constant to it and leaves the cepstra alone."""
    f = structure_features(A, FPS)
    B = A.copy()
    B[:, 0] += gain
    assert f.shape == (len(STRUCTURE_NAMES),) and np.isfinite(f).all()
    np.testing.assert_allclose(structure_features(B, FPS), f, rtol=1e-9, atol=1e-9)


def test_each_statistic_has_the_sign_phonetics_says(rng) -> None:
    with_in = np.mean([_s(_event(rng, inspiration=True)) for _ in range(4)], axis=0)
    without = np.mean([_s(_event(rng)) for _ in range(4)], axis=0)
    print(f"[structure] inspiration vs none: pre level {with_in[IDX['pre_level_db']]:.1f} / "
          f"{without[IDX['pre_level_db']]:.1f} dB, pre energy {with_in[IDX['pre_energy_db']]:.1f} / "
          f"{without[IDX['pre_energy_db']]:.1f} dB")
    for name in ("pre_level_db", "pre_active_fraction", "pre_energy_db"):
        assert with_in[IDX[name]] > without[IDX[name]] + (0.3 if name == "pre_active_fraction" else 6.0), name
    bout = _s(_event(rng, bursts=3, tail_s=0.05))
    single = _s(_event(rng, tail_s=0.05))
    assert np.exp(bout[IDX["log_bursts"]]) == pytest.approx(3) and np.exp(single[IDX["log_bursts"]]) == pytest.approx(1)
    assert bout[IDX["log_burst_spacing_s"]] == pytest.approx(np.log1p(0.3), abs=0.05)
    long_tail, short_tail = _s(_event(rng, tail_s=0.25)), _s(_event(rng, tail_s=0.03))
    assert long_tail[IDX["log_tail_s"]] > short_tail[IDX["log_tail_s"]] + np.log(3)


def _structured_set(rng: np.random.Generator, n: int) -> tuple[list[np.ndarray], list[str], list[str]]:
    """``n`` 'sneezes' (an inspiration, one release, a long tail) and ``n`` 'laughs' (a bout of 4
    short releases), varied, each its own speaker."""
    X, y, g = [], [], []
    for i in range(n):
        X.append(mfcc(_event(rng, inspiration=True, tail_s=rng.uniform(0.12, 0.2)), SR, FPS))
        X.append(mfcc(_event(rng, bursts=4, tail_s=rng.uniform(0.03, 0.05), gap_s=rng.uniform(0.18, 0.26)), SR, FPS))
        y += ["sneeze", "laugh"]
        g += [f"s{i}", f"l{i}"]
    return X, y, g


def test_the_structure_check_rejects_an_event_unlike_its_action_and_keeps_targets(tmp_path, rng) -> None:
    X, y, g = _structured_set(rng, 14)
    clf = ActionClassifier(fps=FPS, sr=SR, max_false_reject=0.0, structure_check=0.1).fit(X, y, g)
    assert clf.s_actions_ == ("laugh", "sneeze") and np.isfinite(clf.s_limit_).all()
    Xh, yh, _ = _structured_set(np.random.default_rng(99), 10)  # held-out targets of the same kinds
    kept = [clf.predict(a)[0] == lab for a, lab in zip(Xh, yh)]
    # a release with a sneeze's tail but two of them and no inspiration: near no action's structure
    odd = mfcc(_event(rng, bursts=2, tail_s=0.15, gap_s=0.9), SR, FPS)
    lp, dist, struct = clf.open_set_scores(odd)
    called = clf.decide(lp)[0]
    print(f"[structure check] limits {np.round(clf.s_limit_, 2)}, held-out kept {np.mean(kept):.2f}, "
          f"odd event called {called} at structure distances {np.round(struct, 1)}")
    assert np.mean(kept) >= 0.75       # calibrated at 10 % per action on the inner folds
    assert called in ("laugh", "sneeze") and clf.predict(odd)[0] == "other"
    back = ActionClassifier.load(clf.save(tmp_path / "s.npz"))
    np.testing.assert_allclose(back.structure_distances(odd), struct, rtol=1e-12)
    assert back.predict(odd)[0] == "other" and back.s_actions_ == clf.s_actions_
    meta, arr = load_arrays(tmp_path / "s.npz", "nsa-action-classifier", 2)
    arr = dict(arr)
    meta = {k: v for k, v in meta.items() if k not in ("arrays", "digest", "format", "format_version")}
    arr["s_limit"] = np.array([np.nan, 1.0])
    save_arrays(tmp_path / "bad.npz", "nsa-action-classifier", 2, arr, meta)
    with pytest.raises(ModelFileError, match="s_limit"):
        ActionClassifier.load(tmp_path / "bad.npz")
    del arr["s_precision"]
    save_arrays(tmp_path / "bad2.npz", "nsa-action-classifier", 2, arr, meta)
    with pytest.raises(ModelFileError, match="s_precision"):
        ActionClassifier.load(tmp_path / "bad2.npz")


def test_bad_input_is_a_clear_error(rng) -> None:
    for bad in (np.zeros(10), np.zeros((2, 13)), np.zeros((10, 1)), np.full((10, 13), np.nan)):
        with pytest.raises(InputError, match="MFCCs"):
            structure_features(bad, FPS)
    with pytest.raises(InputError, match="fps"):
        structure_features(np.zeros((10, 13)), 0.0)
    with pytest.raises(InputError, match="structure_check"):
        ActionClassifier(structure_check=1.0)
    X, y, _ = _structured_set(rng, 2)
    with pytest.raises(InputError, match="inner folds"):   # 2 speakers per action: nothing to hold out
        ActionClassifier(fps=FPS, sr=SR, structure_check=0.1, inner_folds=2).fit(X, y, ["a", "b", "c", "d"])


@pytest.mark.slow   # ~20 classifier fits (two variants x 3 folds x inner folds): ~30 s of CPU
def test_the_open_set_evaluation_scores_variants_without_seeing_the_real_non_targets(rng) -> None:
    """``open_set_evaluate`` (the variant study's runs): with ``score_real=False`` the folder's
    non-target clips are never scored; a never-trained set (``extra_heldout``) is; the structure
    check rejects events built unlike either action that the checks-off classifier lets through."""
    from nsa.research.classifier_cv import LabelledSet, open_set_evaluate, rejection_attribution

    X, y, g = _structured_set(rng, 10)
    coughs = [mfcc(_event(rng, bursts=2, tail_s=0.04, gap_s=0.35), SR, FPS) for _ in range(3)]
    data = LabelledSet([*X, *coughs], np.array([*y, *["other"] * 3]), np.array([*y, *["cough"] * 3]),
                       np.array([*g, "c0", "c1", "c2"]))
    hum = [mfcc((0.3 * np.sin(2 * np.pi * 150 * np.arange(SR) / SR)).astype(np.float32), SR, FPS) for _ in range(4)]
    odd = [mfcc(_event(rng, bursts=2, tail_s=0.15, gap_s=0.9), SR, FPS) for _ in range(6)]
    res = {name: open_set_evaluate(data, {"hum": hum}, n_folds=3,
                                   options={"max_false_reject": 0.0, "inner_folds": 3, **opts},
                                   extra_heldout={"odd": odd}, score_real=False, heldout=False)
           for name, opts in (("off", {}), ("structure", {"structure_check": 0.1}))}
    print("[open set variants]", {n: (r["all_families"]["extra_rejection"], r["all_families"]["false_rejection"])
                                  for n, r in res.items()})
    for r in res.values():
        assert r["all_families"]["real_rejection"] == {} and r["all_families"]["real_rejection_all"] is None
        assert r["heldout"] == []
    assert res["structure"]["all_families"]["extra_rejection"]["odd"] >= 0.8
    assert res["off"]["all_families"]["extra_rejection"]["odd"] <= 0.2
    assert res["structure"]["all_families"]["false_rejection"] <= 0.3
    att = rejection_attribution(data, {"hum": hum}, {"max_false_reject": 0.0, "inner_folds": 3, "structure_check": 0.1},
                                n_folds=3)
    assert {a: att[a]["n"] for a in ("laugh", "sneeze")} == {"laugh": 10, "sneeze": 10}
    for a in att.values():   # every rejection is the argmax's or a check's; the floor and distance are off
        assert a["floor"] == a["distance"] == 0 and a["structure_only"] <= a["structure"]
        assert a["rejected"] == a["argmax_other"] + a["structure_only"]
