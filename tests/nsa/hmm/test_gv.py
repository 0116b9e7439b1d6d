"""Global-variance compensation: matches the training takes' variance, keeps mean and timing."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.errors import InputError
from nsa.hmm.gv import compensate, group_variance, gv_gains, gv_target, take_variances


def test_target_is_the_mean_per_take_variance_not_the_pooled_one(rng) -> None:
    a = rng.normal(0.0, 1.0, (200, 2))
    b = rng.normal(10.0, 2.0, (100, 2))  # another take, offset: pooled variance would be ~30
    V = np.vstack([a, b])
    assert np.allclose(take_variances(V, [200, 100]), [a.var(0), b.var(0)])
    assert np.allclose(gv_target(V, [200, 100]), (a.var(0) + b.var(0)) / 2)
    with pytest.raises(InputError, match="lengths"):
        take_variances(V, [200, 50])


def test_compensation_restores_the_variance_of_a_shrunk_trajectory(rng) -> None:
    t = np.arange(300)
    truth = np.stack([5 * np.sin(2 * np.pi * t / 50), 2 * np.sin(2 * np.pi * t / 23)], axis=1)
    smoothed = 1.0 + 0.4 * truth  # over-smoothed: right shape and timing, 40 % of the swing
    target = truth.var(axis=0)
    out = compensate(smoothed, target)
    assert np.allclose(out.var(axis=0), target)
    assert np.allclose(out.mean(axis=0), smoothed.mean(axis=0))
    assert np.allclose(out - out.mean(0), truth - truth.mean(0))  # shape and timing kept
    # gains only raise, and are capped
    assert np.allclose(compensate(truth * 2, target), truth * 2)
    assert np.allclose(gv_gains(0.01 * truth, target, max_gain=3.0), 3.0)
    assert np.allclose(gv_gains(np.zeros((10, 2)), target), 1.0)


def test_group_variance_per_marker_group(rng) -> None:
    X = np.zeros((50, 30, 3))
    X[:, 27, 1] = rng.normal(0, 2.0, 50)  # CHIN moves in y only
    gv = group_variance(X)
    assert gv["jaw"] == pytest.approx(X[:, 27, 1].var() / 3)
    assert gv["brows"] == 0.0 and set(gv) >= {"brows", "lids", "mouth", "jaw"}
