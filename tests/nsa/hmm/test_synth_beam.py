"""avhmm+'s candidate search: the beam keeps the k cheapest frames and samples exact ties evenly
(so it does not depend on how the costs were rounded), the min-marginal passes are the
frame-by-frame ones bit for bit, and the reduced audio context is the exact cost when it keeps
every direction."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.errors import InputError
from nsa.hmm import viterbi
from nsa.hmm.synth import FixedLagSynthesizer, SynthOptions, Synthesizer, cheapest, cheapest_rows

PLUS = SynthOptions(context=3, metric="zscore", scope="all", soft=2.0, beam=40, weight=0.3)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(5, 300), k=st.integers(1, 40), levels=st.integers(1, 12), seed=st.integers(0, 2**31 - 1))
def test_beam_keeps_the_k_cheapest_and_an_even_sample_of_ties(n, k, levels, seed) -> None:
    k = min(k, n - 1)
    rng = np.random.default_rng(seed)
    cost = rng.integers(0, levels, n).astype(float)   # few levels: many exact ties
    got = cheapest(cost, k)
    assert len(got) == k == len(set(got.tolist()))
    np.testing.assert_array_equal(np.sort(cost[got]), np.sort(cost)[:k])
    # the same frames when the costs carry rounding noise far below the tie tolerance
    noisy = cost * (1 + 1e-13 * rng.standard_normal(n))
    np.testing.assert_array_equal(np.sort(cheapest(noisy, k)), np.sort(got))
    # the tied frames kept spread over all of them (first and last tied frame included)
    v = np.sort(cost)[k - 1]
    tied = np.flatnonzero(cost == v)
    kept = np.sort(got[cost[got] == v])
    if 1 < len(kept) < len(tied):
        assert kept[0] == tied[0] and kept[-1] == tied[-1]
    # the rows form (each row's search narrowed by the previous row's choice): the same choice
    rows = np.vstack([cost, cost[::-1], np.roll(cost, 1), rng.integers(0, levels, (3, n))])
    np.testing.assert_array_equal(np.sort(cheapest_rows(rows, k), 1),
                                  np.sort(np.stack([cheapest(r, k) for r in rows]), 1))


def _min_marginals_frame_by_frame(unary, visual, weight):
    """The passes as they were: candidate_step forward and backward (the reference)."""
    T = len(unary)
    fwd = [np.asarray(unary[0], dtype=float)]
    for t in range(1, T):
        fwd.append(viterbi.candidate_step(fwd[-1], visual[t - 1], unary[t], visual[t], weight)[0])
    out, beta = [None] * T, np.zeros(len(unary[-1]))
    out[-1] = fwd[-1]
    for t in range(T - 2, -1, -1):
        beta = viterbi.candidate_step(unary[t + 1] + beta, visual[t + 1], np.zeros(len(unary[t])),
                                      visual[t], weight)[0]
        out[t] = fwd[t] + beta
    return out


@pytest.mark.parametrize("sizes", [[64] * 30, [5, 40, 1, 17, 64, 3]])
def test_min_marginals_are_the_frame_by_frame_passes_bit_for_bit(rng, sizes) -> None:
    unary = [rng.random(n) * 5 for n in sizes]
    visual = [rng.normal(size=(n, 5)) for n in sizes]
    ref = _min_marginals_frame_by_frame(unary, visual, 0.3)
    got = viterbi.candidate_min_marginals(unary, visual, 0.3)
    assert all(np.array_equal(a, b) for a, b in zip(ref, got))


def test_context_dims_keeping_every_direction_is_the_exact_cost(chain_data, chain_model) -> None:
    """A projection onto all (2w+1)·D principal directions is a rotation: the same costs, so the
    same candidates and output (up to rounding)."""
    A = chain_data[2][0][1][:150]
    full = (2 * PLUS.context + 1) * chain_model.n_audio_features_
    from dataclasses import replace
    exact = Synthesizer(chain_model, options=PLUS)
    rotated = Synthesizer(chain_model, options=replace(PLUS, context_dims=full))
    W, states = exact.clip_window(A), np.zeros(len(A), dtype=int)
    for a, b in zip(exact.all_candidates(W, states), rotated.all_candidates(W, states)):
        np.testing.assert_array_equal(np.sort(a[0]), np.sort(b[0]))
        np.testing.assert_allclose(np.sort(a[1]), np.sort(b[1]), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(rotated.synthesize_params(A), exact.synthesize_params(A), atol=1e-8)
    fewer = Synthesizer(chain_model, options=replace(PLUS, context_dims=4))
    assert fewer._audio_white[0].shape[1] == 4


def test_fixed_lag_with_a_reduced_context_is_the_offline_result(chain_data, chain_model) -> None:
    from dataclasses import replace
    opts = replace(PLUS, context_dims=6)
    A = chain_data[2][1][1][:120]
    offline = Synthesizer(chain_model, options=opts).synthesize_params(A)
    online = FixedLagSynthesizer(chain_model, lag=500, options=opts)
    assert all(online.push_params(a) is None for a in A)
    np.testing.assert_allclose(online.flush_params(), offline, rtol=1e-12, atol=1e-12)


def test_reduced_context_options_are_checked() -> None:
    with pytest.raises(InputError, match="context_dims"):
        SynthOptions(context_dims=8)                         # metric "state": one covariance per state
    with pytest.raises(InputError, match="context_whiten"):
        SynthOptions(metric="zscore", scope="all", context_whiten=True)
    with pytest.raises(InputError, match="context_dims"):
        SynthOptions(metric="zscore", scope="all", context_dims=-1)
