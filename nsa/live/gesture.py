"""The onset gesture: what the face does between a model being chosen and the fixed-lag
synthesiser's first frame (its lag, 133 ms at the shipped lag 8).

The audio HMM of the chosen model is filtered forward over the event so far (causal, no
look-ahead) and the face is the posterior-weighted mean of its states' visual means, retargeted
to servos: the paper's state-means rendering, run at lag 0. It is coarse (docs/results/
latency.md measures what it costs) but it is the chosen action's own motion, it starts on the
frame of the choice, and the synthesised motion cross-fades over it as soon as it arrives.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from nsa.hmm.avhmm import AVHMM
from nsa.live.ports import Retargeter
from nsa.prep.pipeline import Preprocessor


class OnsetGesture:
    """``start(A)`` on the event's frames so far, then ``push(a)`` per frame -> servo pose (n,)."""

    def __init__(self, model: AVHMM, preprocessor: Preprocessor, retarget: Retargeter):
        self.model = model
        self._log_start, self._log_trans = model.log_params()
        frames = np.asarray(preprocessor.inverse(model.means_))
        self.poses = np.asarray(retarget.markers_to_servos(frames))  # (K, n)
        self._frames = frames.reshape(len(frames), -1)                # (K, the model's channels)
        self._alpha: np.ndarray | None = None

    def start(self, A: np.ndarray) -> np.ndarray | None:
        self._alpha = None
        pose = None
        for a in A:
            pose = self.push(a)
        return pose

    def push(self, a: np.ndarray) -> np.ndarray:
        lf = self.model.audio_log_frameprob(np.asarray(a, dtype=float)[None])[0]
        if self._alpha is None:
            alpha = self._log_start + lf
        else:
            alpha = logsumexp(self._alpha[:, None] + self._log_trans, axis=0) + lf
        self._alpha = alpha - logsumexp(alpha)
        return np.exp(self._alpha) @ self.poses

    def channels(self) -> np.ndarray:
        """The same gesture before the retarget, in the model's own channels (flattened): what
        a blendshape stream sends. Needs a ``push`` first."""
        assert self._alpha is not None
        return np.exp(self._alpha) @ self._frames
