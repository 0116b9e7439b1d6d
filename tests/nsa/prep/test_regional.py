"""Per-region PCA: every region's reconstruction error is bounded, not only the total."""

from __future__ import annotations

import numpy as np

from nsa.markers import N_MARKERS
from nsa.prep.pca import PCA
from nsa.markers import EXPRESSIVE_GROUPS
from nsa.prep.regional import region_errors, regional_pca


def _frames(small_takes, small_prep) -> np.ndarray:
    X = np.concatenate([small_prep.normalise_markers(t.markers, t.performer) for t in small_takes])
    return X.reshape(len(X), 3 * N_MARKERS)


def test_every_region_keeps_its_variance_where_pooled_pca_drops_brows_and_lids(small_takes, small_prep) -> None:
    X = _frames(small_takes, small_prep)
    pooled = PCA(0.95).fit(X)
    regional = regional_pca(X, 0.95)
    # one orthonormal basis: an ordinary PCA round trip
    C = regional.components_
    assert np.allclose(C @ C.T, np.eye(len(C)), atol=1e-10)
    assert np.allclose(np.abs(C).sum(0)[:15], 0.0)  # the 5 skull markers (first in order) carry none
    e_pool, e_reg = region_errors(X, pooled), region_errors(X, regional)
    for g in EXPRESSIVE_GROUPS:
        assert e_reg[g]["unexplained"] <= 0.05 + 1e-9, (g, e_reg[g])
    worst_pooled = max(e_pool[g]["unexplained"] for g in ("brows", "lids"))
    print({g: (round(e_pool[g]["unexplained"], 3), round(e_reg[g]["unexplained"], 3)) for g in e_reg})
    assert worst_pooled > 0.05  # what the issue reports: the pooled PCA loses the upper face
