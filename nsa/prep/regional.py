"""Per-region PCA: every face region keeps its own share of variance, so brows and lids survive.

A PCA of the whole face at 95 % keeps what moves most, and the jaw moves most: on the corpus 5
components keep 96 % of the variance, the jaw carries ~85 % of it, and the brows and lids are
largely in the 5 % thrown away. Here each region (``nsa.markers.EXPRESSIVE_GROUPS``: the skull
markers left out, after alignment they move only by capture noise) gets its own PCA kept at
``variance`` of *its* variance, so the reconstruction error of every region is bounded by
``1 − variance`` of that region's variance, not only the total.

The regions' components have disjoint support, so together they are still one orthonormal basis
of the marker space: the result is an ordinary fitted :class:`nsa.prep.pca.PCA` (``transform``,
``inverse``, storage unchanged), with its components ordered by explained variance.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from nsa.errors import InputError
from nsa.markers import EXPRESSIVE_GROUPS, MARKER_GROUPS, N_MARKERS, indices
from nsa.prep.pca import PCA


def _columns(names: tuple[str, ...]) -> np.ndarray:
    return (3 * np.asarray(indices(names))[:, None] + np.arange(3)[None]).ravel()


def regional_pca(X: np.ndarray, variance: float = 0.95,
                 regions: Mapping[str, tuple[str, ...]] | None = None) -> PCA:
    """A PCA of ``X`` (N, 90) whose components are per-region PCAs, each kept at ``variance``."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3 * N_MARKERS or X.shape[0] < 2:
        raise InputError(f"regional PCA needs (N>=2, {3 * N_MARKERS}) frames, got {X.shape}", field="pca")
    regions = EXPRESSIVE_GROUPS if regions is None else regions
    rows, var = [], []
    for names in regions.values():
        cols = _columns(names)
        p = PCA(variance).fit(X[:, cols])
        full = np.zeros((p.n_components_, X.shape[1]))
        full[:, cols] = p.components_
        rows.append(full)
        var.append(p.explained_variance_)
    comps, ev = np.vstack(rows), np.concatenate(var)
    order = np.argsort(ev)[::-1]
    out = PCA(variance)
    out.mean_ = X.mean(axis=0)
    out.components_ = comps[order]
    out.explained_variance_ = ev[order]
    total = (X - out.mean_).var(axis=0, ddof=1).sum()
    out.explained_variance_ratio_ = out.explained_variance_ / total if total > 0 else np.zeros_like(ev)
    out.n_components_ = len(order)
    return out


def region_errors(X: np.ndarray, pca: PCA, groups: Mapping[str, tuple[str, ...]] = MARKER_GROUPS
                  ) -> dict[str, dict[str, float]]:
    """Per region: RMS reconstruction error (mm, per marker 3-D distance) of frames ``X`` (N, 90)
    through ``pca``, and the fraction of the region's variance left unexplained."""
    X = np.asarray(X, dtype=np.float64)
    R = X - pca.inverse(pca.transform(X))
    out = {}
    for g, names in groups.items():
        cols = _columns(names)
        err = R[:, cols].reshape(len(X), -1, 3)
        v = X[:, cols].var(axis=0).sum()
        out[g] = {"rms_mm": float(np.sqrt((err ** 2).sum(-1).mean())),
                  "unexplained": float((R[:, cols] ** 2).mean(0).sum() / v) if v > 0 else 0.0}
    return out
