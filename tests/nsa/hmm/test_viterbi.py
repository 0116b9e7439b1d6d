"""The dynamic-programming kernels against brute force over every path on small cases."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import logsumexp

from nsa.hmm import viterbi


def _random_hmm(rng, K, T):
    start = rng.dirichlet(np.ones(K))
    trans = rng.dirichlet(np.ones(K), size=K)
    frame = rng.normal(size=(T, K)) * 2.0
    return np.log(start), np.log(trans), frame


def _path_logp(ls, lt, lf, path):
    return ls[path[0]] + lf[0, path[0]] + sum(lt[path[t - 1], path[t]] + lf[t, path[t]]
                                              for t in range(1, len(path)))


@settings(derandomize=True, max_examples=40, deadline=None)
@given(K=st.integers(1, 3), T=st.integers(1, 6), seed=st.integers(0, 10_000))
def test_viterbi_and_forward_match_brute_force(K, T, seed):
    ls, lt, lf = _random_hmm(np.random.default_rng(seed), K, T)
    paths = list(itertools.product(range(K), repeat=T))
    logps = np.array([_path_logp(ls, lt, lf, p) for p in paths])
    logp, path = viterbi.viterbi(ls, lt, lf)
    np.testing.assert_allclose(logp, logps.max(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(_path_logp(ls, lt, lf, path), logps.max(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(viterbi.forward_logprob(ls, lt, lf), logsumexp(logps), rtol=1e-12)


def test_viterbi_handles_forbidden_transitions():
    # A left-to-right chain with -inf entries: the path must respect the zeros.
    ls = np.array([0.0, -np.inf, -np.inf])
    lt = np.array([[np.log(0.5), np.log(0.5), -np.inf],
                   [-np.inf, np.log(0.5), np.log(0.5)],
                   [-np.inf, -np.inf, 0.0]])
    lf = np.array([[0, 5, 5], [0, 5, 5], [5, 0, 0], [0, 0, 5.0]])
    logp, path = viterbi.viterbi(ls, lt, lf)
    assert path[0] == 0 and np.all(np.diff(path) >= 0) and np.isfinite(logp)


def test_empty_clip_gives_empty_path():
    logp, path = viterbi.viterbi(np.zeros(2), np.zeros((2, 2)), np.empty((0, 2)))
    assert logp == 0.0 and path.shape == (0,)
    assert viterbi.candidate_viterbi([], [])[1].shape == (0,)


@settings(derandomize=True, max_examples=40, deadline=None)
@given(T=st.integers(1, 5), seed=st.integers(0, 10_000), weight=st.sampled_from([0.0, 0.3, 1.0, 4.0]))
def test_candidate_viterbi_matches_brute_force(T, seed, weight):
    rng = np.random.default_rng(seed)
    sizes = rng.integers(1, 4, size=T)
    unary = [rng.random(p) * 3 for p in sizes]
    visual = [rng.normal(size=(p, 2)) for p in sizes]

    def cost(path):
        c = sum(unary[t][i] for t, i in enumerate(path))
        return c + weight * sum(((visual[t][path[t]] - visual[t + 1][path[t + 1]]) ** 2).sum()
                                for t in range(T - 1))

    best = min(cost(p) for p in itertools.product(*[range(p) for p in sizes]))
    got, path = viterbi.candidate_viterbi(unary, visual, weight)
    np.testing.assert_allclose(got, best, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(cost(path), best, rtol=1e-10, atol=1e-10)


def test_sq_dists_matches_direct(rng):
    a, b = rng.normal(size=(7, 4)), rng.normal(size=(5, 4))
    direct = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    np.testing.assert_allclose(viterbi.sq_dists(a, b), direct, rtol=1e-10, atol=1e-12)
    assert (viterbi.sq_dists(a, a) >= 0).all()


@settings(derandomize=True, max_examples=30, deadline=None)
@given(T=st.integers(1, 4), seed=st.integers(0, 10_000))
def test_min_marginals_match_brute_force(T, seed):
    rng = np.random.default_rng(seed)
    sizes = rng.integers(1, 4, size=T)
    unary = [rng.random(p) * 3 for p in sizes]
    visual = [rng.normal(size=(p, 2)) for p in sizes]

    def cost(path):
        return sum(unary[t][i] for t, i in enumerate(path)) + 0.7 * sum(
            ((visual[t][path[t]] - visual[t + 1][path[t + 1]]) ** 2).sum() for t in range(T - 1))

    paths = list(itertools.product(*[range(p) for p in sizes]))
    got = viterbi.candidate_min_marginals(unary, visual, 0.7)
    for t in range(T):
        for i in range(sizes[t]):
            best = min(cost(p) for p in paths if p[t] == i)
            np.testing.assert_allclose(got[t][i], best, rtol=1e-10, atol=1e-10)


def test_candidate_step_in_blocks_equals_the_dense_step(rng):
    # 3000 x 2000 scores exceed one block, so the blocked path is exercised.
    prev, cur = rng.normal(size=(3000, 4)), rng.normal(size=(2000, 4))
    acc, unary = rng.random(3000), rng.random(2000)
    got, back = viterbi.candidate_step(acc, prev, unary, cur, 0.5)
    dense = acc[None, :] + 0.5 * ((cur[:, None, :] - prev[None, :, :]) ** 2).sum(-1)
    np.testing.assert_array_equal(back, dense.argmin(1))
    np.testing.assert_allclose(got, dense.min(1) + unary, rtol=1e-10)


def test_forward_stays_finite_when_the_scaled_recursion_underflows():
    """Audio far from a model: the state alpha sits in is 2000 nats below the frame's best state,
    which only a forbidden transition reaches. The scaled product underflows to 0; the log-domain
    step gives the exact answer (brute force over all paths)."""
    from itertools import product

    ls = np.array([0.0, -np.inf, -np.inf])
    with np.errstate(divide="ignore"):
        lt = np.log(np.array([[0.9, 0.1, 0.0], [0.0, 0.9, 0.1], [0.0, 0.0, 1.0]]))
    lf = np.array([[0.0, -5.0, -5.0], [-2000.0, -2001.0, 0.0], [-3.0, -2.0, -1.0]])
    with np.errstate(divide="ignore"):
        logps = [ls[p[0]] + sum(lt[a, b] for a, b in zip(p, p[1:])) + sum(lf[t, s] for t, s in enumerate(p))
                 for p in product(range(3), repeat=3)]
    want = logsumexp(logps)
    assert np.isfinite(want)
    np.testing.assert_allclose(viterbi.forward_logprob(ls, lt, lf), want, rtol=1e-12)
    never = lf.copy()
    never[1] = [-np.inf, -np.inf, 0.0]  # only state 2 can emit frame 1, and nothing reaches it
    assert viterbi.forward_logprob(ls, lt, never) == -np.inf
