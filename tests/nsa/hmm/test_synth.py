"""Two-level synthesis on a synthetic chain whose truth is known: accuracy against the mean face,
the exactness of the fixed-lag variant and of an unpruned beam, and bounded output on bad clips."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from nsa.errors import InputError
from nsa.hmm.synth import (FixedLagSynthesizer, SynthOptions, Synthesizer, smooth_path, take_neighbours,
                       window_frames)

PLUS = SynthOptions(context=3, metric="zscore", scope="all", soft=2.0, smooth=2, beam=40)
HARD_PLUS = SynthOptions(context=2, metric="state", scope="state", smooth=1, beam=30, weight=0.5)


def rms(a, b):
    return float(np.sqrt(((a - b) ** 2).sum(-1).mean()))


def test_reproduces_a_training_take_far_better_than_the_mean_face(chain_model):
    m = chain_model
    V, A = m.train_visual_[:150], m.train_audio_[:150]
    out = Synthesizer(m).synthesize_params(A)
    mean_face = rms(V, m.train_visual_.mean(0))
    assert rms(out, V) < 0.25 * mean_face, (rms(out, V), mean_face)


def test_held_out_take_beats_mean_face_and_stays_in_training_frames(chain_data, chain_model):
    _, _, test = chain_data
    V, A, _ = test[0]
    syn = Synthesizer(chain_model)
    out = syn.synthesize_params(A)
    assert rms(out, V) < 0.3 * rms(V, chain_model.train_visual_.mean(0))
    # Unsmoothed output is a path through real training frames.
    train = {tuple(v) for v in chain_model.train_visual_}
    assert all(tuple(v) in train for v in out)


@pytest.mark.parametrize("options", [SynthOptions(), PLUS, HARD_PLUS], ids=["paper", "plus", "hard"])
def test_fixed_lag_longer_than_the_clip_is_the_offline_result(chain_data, chain_model, options):
    A = chain_data[2][1][1][:120]
    offline = Synthesizer(chain_model, options=options).synthesize_params(A)
    online = FixedLagSynthesizer(chain_model, lag=500, options=options)
    assert all(online.push_params(a) is None for a in A)
    np.testing.assert_allclose(online.flush_params(), offline, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("options", [SynthOptions(), PLUS, HARD_PLUS], ids=["paper", "plus", "hard"])
def test_fixed_lag_emits_frame_t_minus_lag_and_converges_with_lag(chain_data, chain_model, options):
    V, A, _ = chain_data[2][1]
    offline = Synthesizer(chain_model, options=options).synthesize_params(A)
    gaps = {}
    shortest = options.context + options.smooth
    for lag in (shortest, shortest + 4, 16, 64):
        fl = FixedLagSynthesizer(chain_model, lag=lag, options=options)
        outs = [fl.push_params(a) for a in A]
        assert all(o is None for o in outs[:lag]) and all(o is not None for o in outs[lag:])
        got = np.vstack([np.array(outs[lag:]).reshape(-1, V.shape[1]), fl.flush_params()])
        assert got.shape == offline.shape
        gaps[lag] = rms(got, offline)
    print("fixed-lag RMS gap to offline by lag:", gaps)
    assert gaps[64] <= gaps[shortest] and gaps[64] < 0.05 * rms(V, 0 * V)


@pytest.mark.parametrize("options", [SynthOptions(), PLUS, HARD_PLUS], ids=["paper", "plus", "hard"])
def test_fixed_lag_state_means_fallback_is_offline_state_means_at_the_same_lag(chain_data, chain_model, options):
    """The live out-of-distribution fallback renders what replay's does (each frame its state's
    visual mean, smoothed as the search's output is) and keeps the search's lag, so switching
    between the two mid-event keeps the motion in time with the voice."""
    V, A, _ = chain_data[2][1]
    offline = Synthesizer(chain_model, options=options)
    want = smooth_path(offline.state_means(A), options.smooth)
    whole = FixedLagSynthesizer(chain_model, lag=500, options=options).fallback()
    assert all(whole.push_params(a) is None for a in A)
    np.testing.assert_allclose(whole.flush_params(), want, rtol=1e-12, atol=1e-12)
    lag = options.context + options.smooth + 4
    search = FixedLagSynthesizer(chain_model, lag=lag, options=options)
    twin = search.fallback()
    outs = [twin.push_params(a) for a in A]
    assert all(o is None for o in outs[:lag]) and all(o is not None for o in outs[lag:])
    # the twin shares the search's set-up but none of its per-clip state
    assert twin.core is search.core and [search.push_params(a) for a in A][lag] is not None
    got = np.vstack([np.array(outs[lag:]).reshape(-1, V.shape[1]), twin.flush_params()])
    assert got.shape == want.shape
    # the state path is decided lag_high frames late: it agrees with the offline path on most frames
    assert np.mean(np.all(np.isclose(got, want), axis=1)) > 0.8
    far = FixedLagSynthesizer(chain_model, lag=500, options=options, state_means=True)
    assert all(far.push_params(a) is None for a in A)
    np.testing.assert_allclose(far.flush_params(), want, rtol=1e-12, atol=1e-12)


def test_unpruned_beam_is_exact_and_a_beam_costs_little(chain_data, chain_model):
    V, A, _ = chain_data[2][0]
    exact = Synthesizer(chain_model).synthesize_params(A)
    largest = int(np.bincount(chain_model.labels_).max())
    same = Synthesizer(chain_model, options=SynthOptions(beam=largest)).synthesize_params(A)
    np.testing.assert_array_equal(same, exact)
    pruned = Synthesizer(chain_model, options=SynthOptions(beam=20)).synthesize_params(A)
    assert rms(pruned, V) < 1.2 * rms(exact, V)


def test_the_candidate_cap_is_exact_below_it_reported_above_it(chain_data, chain_model):
    """The paper's search stays exact while every partition fits max_candidates (the shipped
    corpora); a partition larger than the cap keeps its best candidates by audio cost, and the
    synthesiser counts the frames it cut."""
    V, A, _ = chain_data[2][0]
    largest = int(np.bincount(chain_model.labels_).max())
    exact = Synthesizer(chain_model, options=SynthOptions(max_candidates=None))
    fits = Synthesizer(chain_model, options=SynthOptions(max_candidates=largest))
    np.testing.assert_array_equal(fits.synthesize_params(A), exact.synthesize_params(A))
    assert fits.capped_frames == 0 and Synthesizer(chain_model).options.max_candidates is None  # exact by default
    capped = Synthesizer(chain_model, options=SynthOptions(max_candidates=20))
    got = capped.synthesize_params(A)
    assert capped.capped_frames == len(A)
    assert rms(got, V) < 1.2 * rms(exact.synthesize_params(A), V)
    with pytest.raises(InputError, match="max_candidates"):
        SynthOptions(max_candidates=-1)


def test_state_means_baseline_uses_the_state_path(chain_data, chain_model):
    A = chain_data[2][0][1]
    syn = Synthesizer(chain_model)
    np.testing.assert_array_equal(syn.state_means(A), chain_model.means_[chain_model.decode(A)])


def test_audio_neighbourhoods_stay_inside_clip_and_take(rng):
    A = rng.normal(size=(6, 2))
    W = window_frames(A, 2)
    assert W.shape == (6, 5, 2)
    np.testing.assert_array_equal(W[3], A[1:6])
    np.testing.assert_array_equal(W[0], A[[0, 0, 0, 1, 2]])
    nb = take_neighbours(np.array([3, 4]), 1)
    np.testing.assert_array_equal(nb, [[0, 0, 1], [0, 1, 2], [1, 2, 2],
                                       [3, 3, 4], [3, 4, 5], [4, 5, 6], [5, 6, 6]])


def test_soft_output_tends_to_the_viterbi_path(chain_data, chain_model):
    A = chain_data[2][0][1]
    hard = Synthesizer(chain_model).synthesize_params(A)
    soft = Synthesizer(chain_model, options=SynthOptions(soft=1e-9)).synthesize_params(A)
    np.testing.assert_allclose(soft, hard, atol=1e-9)


def test_smoothing_keeps_constants_and_shrinks_jitter(rng):
    np.testing.assert_allclose(smooth_path(np.ones((9, 2)), 3), np.ones((9, 2)), rtol=1e-12)
    X = rng.normal(size=(200, 1))
    assert np.diff(smooth_path(X, 2), axis=0).std() < 0.6 * np.diff(X, axis=0).std()


@pytest.mark.parametrize("kind", ["empty", "one frame", "silence", "far outside"])
def test_awkward_clips_give_bounded_finite_output(chain_model, kind, caplog):
    m = chain_model
    A = {"empty": np.empty((0, 6)), "one frame": m.train_audio_[:1],
         "silence": np.zeros((50, 6)), "far outside": m.train_audio_[:50] + 1e4}[kind]
    lo, hi = m.train_visual_.min(0), m.train_visual_.max(0)
    with caplog.at_level(logging.WARNING):
        for opts in (SynthOptions(), PLUS):
            out = Synthesizer(m, options=opts).synthesize_params(A)
            assert out.shape == (len(A), 5) and np.isfinite(out).all()
            assert ((out >= lo - 1e-9) & (out <= hi + 1e-9)).all()
            fl = FixedLagSynthesizer(m, lag=8, options=opts)
            got = [o for a in A if (o := fl.push_params(a)) is not None]
            assert len(got) + len(fl.flush_params()) == len(A)
    if kind in ("empty", "far outside"):
        assert caplog.records, "expected a warning"


def test_bad_options_and_audio_are_clear_errors(chain_model):
    with pytest.raises(InputError, match="weight"):
        SynthOptions(weight=-1.0)
    with pytest.raises(InputError, match="beam"):
        SynthOptions(beam=0)
    with pytest.raises(InputError, match="lag"):
        FixedLagSynthesizer(chain_model, lag=-1)
    with pytest.raises(InputError, match="look-ahead"):
        FixedLagSynthesizer(chain_model, lag=4, options=PLUS)
    with pytest.raises(InputError, match="metric"):
        SynthOptions(scope="all")
    with pytest.raises(InputError, match="unknown keys"):
        SynthOptions.from_dict({"wieght": 1.0})
    with pytest.raises(InputError, match=r"\(frames, 6\)"):
        Synthesizer(chain_model).synthesize_params(np.zeros((5, 4)))
    with pytest.raises(InputError, match="preprocessor"):
        Synthesizer(chain_model).synthesize(chain_model.train_audio_[:3])


def test_markers_through_a_real_preprocessor(chain_data, tiny_preprocessor, rng):
    # A model whose visual space is the preprocessor's PCA space, end to end to (T, 30, 3).
    from nsa.hmm.avhmm import AVHMM

    d = tiny_preprocessor.n_components_
    Vs = [rng.normal(size=(120, d)) for _ in range(2)]
    As = [v[:, :3] @ rng.normal(size=(3, 4)) for v in Vs]
    m = AVHMM(n_states=3, n_restarts=1).fit(Vs, As)
    X = Synthesizer(m, tiny_preprocessor).synthesize(As[0])
    assert X.shape == (120, 30, 3) and np.isfinite(X).all()
    fl = FixedLagSynthesizer(m, tiny_preprocessor, lag=2)
    frames = [x for a in As[0] if (x := fl.push(a)) is not None]
    assert frames[0].shape == (30, 3) and len(frames) + len(fl.flush()) == 120
