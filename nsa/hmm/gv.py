"""Against over-smoothing: global-variance (GV) compensation (after Toda & Tokuda 2007).

HMM synthesis regresses to the mean: Viterbi over state partitions, min-marginal soft averages
and model averaging all shrink the motion, so a synthesised laugh moves less than any laugh in
the data. Toda & Tokuda's remedy is to make the synthesised trajectory's *global variance* (its
variance over the utterance, per dimension) match the GV the training utterances have. We use
the closed-form version of that: scale each dimension's deviation from the clip's own mean by
``sqrt(GV_target / GV_synth)``, which matches the GV exactly and keeps the mean and the timing.

The target is the mean over the model's training takes of each take's variance (per-take
variance, not the pooled variance of all frames, which would add the spread between takes).
Gains are only ever >= 1 (a clip that already moves as much as the data is left alone) and are
capped (``max_gain``) so a nearly still synthesis of a quiet clip is not blown up into noise.
Pure functions of arrays.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from nsa.errors import InputError
from nsa.markers import MARKER_GROUPS, indices

#: Largest gain applied to any dimension.
MAX_GAIN = 3.0
#: Low-pass (frames) separating the motion GV scales from the frame-to-frame jitter it keeps.
SMOOTH_SIGMA = 2.0


def take_variances(V: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Per-take variance (n_takes, d) of the frames ``V`` (N, d) split into takes of ``lengths``."""
    V = np.asarray(V, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.int64)
    if V.ndim != 2 or lengths.sum() != len(V) or np.any(lengths < 1):
        raise InputError(f"lengths {lengths.tolist()} do not split {V.shape} frames into takes",
                         field="lengths")
    return np.stack([v.var(axis=0) for v in np.split(V, np.cumsum(lengths)[:-1])])


def gv_target(V: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The GV to match (d,): the mean over training takes of each take's variance."""
    return take_variances(V, lengths).mean(axis=0)


def gv_gains(V: np.ndarray, target: np.ndarray, max_gain: float = MAX_GAIN) -> np.ndarray:
    """Per-dimension gains (d,) in ``[1, max_gain]`` that bring ``V``'s variance to ``target``."""
    V = np.asarray(V, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if V.ndim != 2 or target.shape != (V.shape[1],):
        raise InputError(f"expected V (T, d) and a target (d,), got {V.shape} and {target.shape}",
                         field="gv")
    if len(V) < 2:
        return np.ones(V.shape[1])
    var = V.var(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.sqrt(np.where(var > 0, target / var, 1.0))
    return np.clip(np.nan_to_num(g, nan=1.0, posinf=max_gain), 1.0, max_gain)


def compensate(V: np.ndarray, target: np.ndarray, max_gain: float = MAX_GAIN,
               sigma: float = SMOOTH_SIGMA) -> np.ndarray:
    """``V`` (T, d) with each dimension's slow deviation from its clip mean scaled so that the
    whole has the target GV.

    Only the part of ``V`` below a Gaussian low-pass of ``sigma`` frames is scaled: a soft average
    of training frames jitters from frame to frame, and scaling that jitter would add velocity
    error without adding motion (Toda & Tokuda keep the trajectory smooth through the delta
    features; this is the closed-form stand-in). ``sigma = 0`` scales everything."""
    from scipy.ndimage import gaussian_filter1d

    V = np.asarray(V, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if len(V) < 2:
        return V.copy()
    m = V.mean(axis=0)
    slow = gaussian_filter1d(V, sigma, axis=0, mode="nearest") if sigma > 0 else V
    fast = V - slow
    # Var(m + g(slow - m) + fast) ~ g² var(slow) + var(fast) (+ the cross term, small by design)
    g = gv_gains(slow, np.maximum(target - fast.var(axis=0), 0.0), max_gain)
    return m + (slow - m) * g + fast


def group_variance(X: np.ndarray, groups: Mapping[str, tuple[str, ...]] = MARKER_GROUPS
                   ) -> dict[str, float]:
    """Variance of markers ``X`` (T, 30, 3) mm over the clip, per marker group: the mean over the
    group's markers of the summed x/y/z variance (mm²)."""
    X = np.asarray(X, dtype=np.float64)
    per_marker = X.var(axis=0).sum(axis=-1)
    return {g: float(per_marker[indices(names)].mean()) for g, names in groups.items()}
