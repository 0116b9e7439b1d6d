"""Pure Gaussian kernels shared by the HMMs, the partitions and the synthesis costs.

A covariance enters once as its Cholesky factor ``L`` (``Σ = L Lᵀ``); ``whiten`` maps a vector to
``L⁻¹ x`` so that every Mahalanobis distance downstream is a Euclidean one.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular

_LOG_2PI = float(np.log(2.0 * np.pi))


def cholesky(covars: np.ndarray, floor: float = 1e-9) -> np.ndarray:
    """Cholesky factors of ``(K, D, D)`` covariances, adding jitter to any that is not PD."""
    out = np.empty_like(covars, dtype=float)
    for k, c in enumerate(covars):
        c = 0.5 * (c + c.T)
        jitter = 0.0
        while True:
            try:
                out[k] = np.linalg.cholesky(c + jitter * np.eye(len(c)))
                break
            except np.linalg.LinAlgError:
                jitter = max(floor, jitter * 10.0, floor * np.trace(c) / len(c))
    return out


def floor_eigenvalues(covars: np.ndarray, floor: float) -> np.ndarray:
    """``(K, D, D)`` covariances with every eigenvalue raised to at least ``floor`` (PD for sure)."""
    w, U = np.linalg.eigh(0.5 * (covars + np.swapaxes(covars, 1, 2)))
    return np.einsum("kij,kj,klj->kil", U, np.maximum(w, floor), U)


def whiten(X: np.ndarray, chol: np.ndarray, mean: np.ndarray | None = None) -> np.ndarray:
    """``L⁻¹ (x − mean)`` for each row of ``X`` (N, D) under one Cholesky factor ``L`` (D, D)."""
    Y = X if mean is None else X - mean
    return solve_triangular(chol, Y.T, lower=True, check_finite=False).T


def mahalanobis_sq(X: np.ndarray, means: np.ndarray, chols: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance of each row of ``X`` to each Gaussian: ``(N, K)``."""
    out = np.empty((X.shape[0], means.shape[0]))
    for k in range(means.shape[0]):
        Z = whiten(X, chols[k], means[k])
        out[:, k] = np.einsum("ij,ij->i", Z, Z)
    return out


def log_gaussian(X: np.ndarray, means: np.ndarray, chols: np.ndarray) -> np.ndarray:
    """Log density of each row of ``X`` under each full-covariance Gaussian: ``(N, K)``."""
    D = X.shape[1]
    log_det = 2.0 * np.log(np.abs(np.diagonal(chols, axis1=1, axis2=2))).sum(1)
    return -0.5 * (mahalanobis_sq(X, means, chols) + log_det[None, :] + D * _LOG_2PI)
