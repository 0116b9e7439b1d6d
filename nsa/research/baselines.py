"""Baselines the paper's method is measured against, on the same splits (issue 3, §4).

Each maps audio features ``A (T, D)`` to PCA parameters ``V (T, d)``: ``fit(V_list, A_list)``
returns self, ``predict(A)`` gives V. The mean face ignores the audio; kNN (Gutierrez-Osuna style
lookup) and ridge regression see an MFCC context window of ±``window`` frames, standardised with
the training statistics. State means (the paper's named inferior) lives with the synthesiser:
``nsa.hmm.synth.Synthesizer.state_means``.

They see only PCA parameters, so they take marker and tracks data sets alike: the preprocessor
(``nsa.prep.pipeline.Preprocessor`` or ``nsa.prep.tracks.TracksPreprocessor``) maps their output
back to markers or to the channels, where the evaluation measures it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from nsa.errors import InputError


def context_window(A: np.ndarray, window: int) -> np.ndarray:
    """Frames ``t − window .. t + window`` side by side (edges repeat the first/last frame)."""
    if window == 0 or len(A) == 0:
        return A
    padded = np.concatenate([np.repeat(A[:1], window, 0), A, np.repeat(A[-1:], window, 0)])
    return np.hstack([padded[i:i + len(A)] for i in range(2 * window + 1)])


def _stack(V_list: Sequence[np.ndarray], A_list: Sequence[np.ndarray]) -> None:
    if not V_list or len(V_list) != len(A_list):
        raise InputError(f"expected matching non-empty take lists, got {len(V_list)} visual and "
                         f"{len(A_list)} audio", field="V_list")
    for i, (v, a) in enumerate(zip(V_list, A_list)):
        if len(v) != len(a):
            raise InputError(f"visual has {len(v)} frames but audio {len(a)}", field=f"take {i}")


class MeanFace:
    """The training mean of the visual parameters at every frame."""

    def fit(self, V_list: Sequence[np.ndarray], A_list: Sequence[np.ndarray]) -> MeanFace:
        _stack(V_list, A_list)
        self.mean_ = np.concatenate(V_list).mean(0)
        return self

    def predict(self, A: np.ndarray) -> np.ndarray:
        return np.repeat(self.mean_[None], len(A), axis=0)


class _WindowRegressor:
    def __init__(self, window: int = 3):
        self.window = window

    def _features(self, A: np.ndarray) -> np.ndarray:
        return (context_window(np.asarray(A, dtype=float), self.window) - self.mu_) / self.sd_

    def _fit_features(self, V_list, A_list) -> tuple[np.ndarray, np.ndarray]:
        _stack(V_list, A_list)
        F = np.concatenate([context_window(np.asarray(a, dtype=float), self.window) for a in A_list])
        self.mu_, self.sd_ = F.mean(0), np.maximum(F.std(0), 1e-9)
        return (F - self.mu_) / self.sd_, np.concatenate(V_list)


class KnnRegressor(_WindowRegressor):
    """Average visual vector of the ``k`` training frames nearest in MFCC context."""

    def __init__(self, k: int = 5, window: int = 3):
        super().__init__(window)
        self.k = k

    def fit(self, V_list, A_list) -> KnnRegressor:
        from sklearn.neighbors import KNeighborsRegressor

        F, V = self._fit_features(V_list, A_list)
        self.model_ = KNeighborsRegressor(n_neighbors=min(self.k, len(F))).fit(F, V)
        return self

    def predict(self, A: np.ndarray) -> np.ndarray:
        if len(A) == 0:
            return np.empty((0, self.model_._y.shape[1]))
        return self.model_.predict(self._features(A))


class RidgeRegressor(_WindowRegressor):
    """Linear map from the standardised MFCC context window to the visual parameters."""

    def __init__(self, alpha: float = 10.0, window: int = 3):
        super().__init__(window)
        self.alpha = alpha

    def fit(self, V_list, A_list) -> RidgeRegressor:
        from sklearn.linear_model import Ridge

        F, V = self._fit_features(V_list, A_list)
        self.model_ = Ridge(alpha=self.alpha).fit(F, V)
        return self

    def predict(self, A: np.ndarray) -> np.ndarray:
        if len(A) == 0:
            return np.empty((0, len(self.model_.intercept_)))
        return self.model_.predict(self._features(A))
