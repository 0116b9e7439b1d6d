"""Global-variance compensation: each group's variance brought to the training takes', with the
mean and the timing kept, gains only raising and capped."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.errors import InputError
from nsa.hmm.gv import compensate, group_target, group_variance
from nsa.markers import MARKER_GROUPS, indices

JAW = indices(MARKER_GROUPS["jaw"])
BROWS = indices(MARKER_GROUPS["brows"])


def _take(t: np.ndarray, jaw_mm: float, brow_mm: float) -> np.ndarray:
    X = np.zeros((len(t), 30, 3))
    X[:, JAW, 1] = -jaw_mm * (0.5 + 0.5 * np.sin(2 * np.pi * t / 40))[:, None]
    X[:, BROWS, 1] = brow_mm * np.sin(2 * np.pi * t / 90)[:, None]
    return X


def test_target_is_the_mean_per_take_variance_not_the_pooled_one() -> None:
    t = np.arange(300)
    a, b = _take(t, 10.0, 2.0), _take(t, 6.0, 1.0) + 5.0  # b offset: pooled variance would add it
    target = group_target([a, b])
    assert target["jaw"] == pytest.approx((group_variance(a)["jaw"] + group_variance(b)["jaw"]) / 2)
    with pytest.raises(InputError, match="at least one"):
        group_target([])
    with pytest.raises(InputError, match=r"\(T, 30, 3\)"):
        group_variance(np.zeros((10, 90)))


def test_compensation_restores_each_groups_variance_of_a_shrunk_trajectory(rng) -> None:
    t = np.arange(400)
    truth = _take(t, 10.0, 2.0)
    target = group_target([truth])
    # over-smoothed synthesis: the right shape and timing at 40 % (jaw) and 35 % (brows) of the
    # swing, plus frame-to-frame jitter
    shrunk = _take(t, 4.0, 0.7) + 1.0 + rng.normal(0, 0.05, truth.shape)
    out = compensate(shrunk, target)
    got = group_variance(out)
    for g in ("jaw", "brows"):
        assert got[g] == pytest.approx(target[g], rel=0.03), g
    assert np.allclose(out.mean(0), shrunk.mean(0), atol=0.02)  # the mean face is kept
    c = np.corrcoef(out[:, JAW[0], 1], truth[:, JAW[0], 1])[0, 1]
    assert c > 0.99  # timing kept
    # jitter dropped: frame-to-frame steps are smoother than the input's
    assert np.abs(np.diff(out[:, 0, 0])).mean() <= np.abs(np.diff(shrunk[:, 0, 0])).mean()


def test_gains_only_raise_and_are_capped() -> None:
    t = np.arange(300)
    truth = _take(t, 10.0, 2.0)
    target = group_target([truth])
    big = _take(t, 20.0, 4.0)
    assert np.allclose(compensate(big, target, sigma=0), big)  # already moves more: unchanged
    tiny = _take(t, 0.1, 0.02)
    out = compensate(tiny, target, sigma=0, max_gain=3.0)
    assert group_variance(out)["jaw"] == pytest.approx(9 * group_variance(tiny)["jaw"])
    still = np.zeros((50, 30, 3))
    assert np.allclose(compensate(still, target), still)
