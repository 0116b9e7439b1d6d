"""PCA of aligned, normalised marker frames: ``x = mean + V @ components``."""

from __future__ import annotations

import numpy as np

from nsa.errors import InputError


class PCA:
    """Keep the leading components that explain ``variance`` of the total (hmmlearn-style
    estimator: hyper-parameters here, fitted attributes end in ``_``)."""

    def __init__(self, variance: float = 0.95, max_components: int | None = None):
        self.variance = variance
        self.max_components = max_components

    def _check(self) -> None:
        if not 0.0 < self.variance <= 1.0:
            raise InputError(f"variance must be in (0, 1], got {self.variance}", field="pca.variance")

    def fit(self, X: np.ndarray) -> PCA:
        """``X`` (N, D) float rows."""
        self._check()
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[0] < 2:
            raise InputError(f"PCA needs (N>=2, D) data, got {X.shape}", field="pca")
        self.mean_ = X.mean(axis=0)
        Xc = X - self.mean_
        # Eigen-decomposition of the D x D covariance: the same components as an SVD of the
        # N x D data (N is tens of thousands of frames, D = 90) at a fraction of the cost.
        var, vecs = np.linalg.eigh(Xc.T @ Xc / (X.shape[0] - 1))
        order = np.argsort(var)[::-1]
        var, vt = np.clip(var[order], 0.0, None), vecs[:, order].T
        # A fixed sign per component (largest loading positive) so refits give the same V.
        vt *= np.sign(vt[np.arange(len(vt)), np.abs(vt).argmax(axis=1)])[:, None]
        self._spectrum = (var, vt)
        return self._keep()

    def _keep(self) -> PCA:
        var, vt = self._spectrum
        ratio = var / var.sum() if var.sum() > 0 else np.zeros_like(var)
        k = int(np.searchsorted(np.cumsum(ratio), self.variance - 1e-12) + 1)
        k = min(k, len(var), self.max_components or len(var))
        self.n_components_ = k
        self.components_ = vt[:k]
        self.explained_variance_ = var[:k]
        self.explained_variance_ratio_ = ratio[:k]
        return self

    def with_variance(self, variance: float) -> PCA:
        """The same fitted decomposition kept at another ``variance`` (no second eigensolve)."""
        if not hasattr(self, "_spectrum"):
            raise InputError("with_variance needs a PCA fitted in this session (fit first)",
                             field="pca")
        out = PCA(variance, self.max_components)
        out._check()
        out.mean_, out._spectrum = self.mean_, self._spectrum
        return out._keep()

    def transform(self, X: np.ndarray) -> np.ndarray:
        return (np.asarray(X, dtype=np.float64) - self.mean_) @ self.components_.T

    def inverse(self, V: np.ndarray) -> np.ndarray:
        return np.asarray(V, dtype=np.float64) @ self.components_ + self.mean_
