"""The audio-visual HMM: EM on the visual data, the audio remap (eqs. 3–4), the partitions, and
the audio HMM's likelihoods checked against hmmlearn's own implementation."""

from __future__ import annotations

import logging
from itertools import permutations

import numpy as np
import pytest
from hmmlearn.hmm import GaussianHMM

from nsa.errors import InputError
from nsa.hmm import gauss
from nsa.hmm.avhmm import AVHMM, audio_remap


def test_fit_recovers_the_generating_states(chain_data, chain_model):
    chain, train, _ = chain_data
    m = chain_model
    assert m.means_.shape == (4, 5) and m.covars_.shape == (4, 5, 5)
    # Up to a relabelling, each learned visual mean sits on a true state mean (noise sd 0.3).
    best = min(permutations(range(4)),
               key=lambda p: np.abs(m.means_[list(p)] - chain.means).sum())
    np.testing.assert_allclose(m.means_[list(best)], chain.means, atol=0.15)
    # Convergence is judged from the likelihood history: it never drops.
    assert np.all(np.diff(m.history_) >= -1e-6 * np.abs(m.history_[1:]))


def test_audio_remap_matches_equations_3_and_4(chain_model, rng):
    m = chain_model
    hmm = GaussianHMM(n_components=4, covariance_type="full", init_params="", params="")
    hmm.startprob_, hmm.transmat_, hmm.means_, hmm.covars_ = (m.startprob_, m.transmat_,
                                                              m.means_, m.covars_)
    gamma = hmm.predict_proba(m.train_visual_, m.lengths_)
    A = m.train_audio_
    means, covars = audio_remap(gamma, A)
    for j in range(4):
        num, den = np.zeros(A.shape[1]), 0.0
        for t in range(len(A)):
            num += gamma[t, j] * A[t]
            den += gamma[t, j]
        mu = num / den
        cov = sum(gamma[t, j] * np.outer(A[t] - mu, A[t] - mu) for t in range(len(A))) / den
        np.testing.assert_allclose(means[j], mu, rtol=1e-10)
        np.testing.assert_allclose(covars[j], cov, rtol=1e-8, atol=1e-12)
    # The fitted model's audio Gaussians are these, plus the documented diagonal floor.
    np.testing.assert_allclose(m.audio_means_, means, rtol=1e-10)
    off = ~np.eye(A.shape[1], dtype=bool)
    np.testing.assert_allclose(m.audio_covars_[:, off], covars[:, off], rtol=1e-10, atol=1e-12)


def test_remap_of_a_state_without_mass_is_the_global_gaussian(rng):
    A = rng.normal(size=(50, 3))
    gamma = np.zeros((50, 2))
    gamma[:, 0] = 1.0
    means, covars = audio_remap(gamma, A)
    np.testing.assert_allclose(means[1], A.mean(0), rtol=1e-12)
    assert np.isfinite(covars).all()


def test_audio_hmm_scores_and_decodes_like_hmmlearn(chain_data, chain_model):
    _, _, test = chain_data
    m = chain_model
    ref = GaussianHMM(n_components=4, covariance_type="full", init_params="", params="")
    ref.startprob_, ref.transmat_ = m.startprob_, m.transmat_
    ref.means_, ref.covars_ = m.audio_means_, m.audio_covars_
    A = test[0][1]
    np.testing.assert_allclose(m.score(A), ref.score(A), rtol=1e-9)
    np.testing.assert_array_equal(m.decode(A), ref.predict(A))


def test_partitions_are_nearest_states_by_mahalanobis(chain_model):
    m = chain_model
    V = m.train_visual_
    direct = np.array([np.argmin([(v - m.means_[k]) @ np.linalg.solve(m.covars_[k], v - m.means_[k])
                                  for k in range(4)]) for v in V])
    np.testing.assert_array_equal(m.labels_, direct)
    # Each frame keeps its paired audio vector.
    assert m.train_audio_.shape == (len(V), 6)


def test_empty_partition_borrows_a_frame_and_warns(caplog, rng):
    V = np.concatenate([rng.normal(size=(60, 2)), rng.normal(size=(60, 2)) + 8])
    A = rng.normal(size=(120, 3))
    m = AVHMM(n_states=2, n_restarts=1).fit([V], [A])
    m.means_ = np.vstack([m.means_, [[100.0, 100.0]]])  # a third state nobody is near
    m.covars_ = np.concatenate([m.covars_, m.covars_[:1]])
    m.n_states = 3
    with caplog.at_level(logging.WARNING):
        labels = m._partition(V)
    assert np.bincount(labels, minlength=3).min() >= 1
    assert "empty partition" in caplog.text


@pytest.mark.parametrize("V_list, A_list, field", [
    ([], [], "V_list"),
    ([np.zeros((30, 2))], [np.zeros((29, 3))], "take 0"),
    ([np.full((30, 2), np.nan)], [np.zeros((30, 3))], "V_list[0]"),
    ([np.zeros(30)], [np.zeros((30, 3))], "V_list[0]"),
    ([np.zeros((5, 2))], [np.zeros((5, 3))], "V_list"),
])
def test_bad_training_input_is_a_clear_error(V_list, A_list, field):
    with pytest.raises(InputError, match=field.replace("[", r"\[").replace("]", r"\]")):
        AVHMM(n_states=4).fit(V_list, A_list)


def test_bad_audio_is_a_clear_error(chain_model):
    with pytest.raises(InputError, match=r"shape \(frames, 6\)"):
        chain_model.score(np.zeros((10, 5)))
    with pytest.raises(InputError, match="NaN"):
        chain_model.decode(np.full((10, 6), np.nan))
    with pytest.raises(InputError, match="not fitted"):
        AVHMM().score(np.zeros((3, 6)))


def test_degenerate_data_survives_restarts(rng):
    # Duplicated frames make full covariances singular for hmmlearn on some seeds; the fit must
    # still return finite, positive-definite Gaussians.
    base = rng.normal(size=(6, 3))
    V = np.repeat(base, 10, axis=0)
    A = rng.normal(size=(60, 2))
    m = AVHMM(n_states=3, n_restarts=3).fit([V], [A])
    for c in (*m.covars_, *m.audio_covars_):
        assert np.linalg.eigvalsh(c).min() > 0
    assert np.isfinite(m.score(A))


def test_log_gaussian_matches_scipy(rng):
    from scipy.stats import multivariate_normal

    X = rng.normal(size=(10, 3))
    means = rng.normal(size=(2, 3))
    covs = np.stack([np.cov(rng.normal(size=(20, 3)), rowvar=False) for _ in range(2)])
    got = gauss.log_gaussian(X, means, gauss.cholesky(covs))
    for k in range(2):
        np.testing.assert_allclose(got[:, k], multivariate_normal(means[k], covs[k]).logpdf(X),
                                   rtol=1e-10)
