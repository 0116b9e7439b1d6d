"""Against over-smoothing: global-variance (GV) compensation (after Toda & Tokuda 2007).

HMM synthesis regresses to the mean: Viterbi over state partitions, min-marginal soft averages
and model averaging all shrink the motion, so a synthesised laugh moves less than any laugh in
the data. Toda & Tokuda's remedy is to make the synthesised trajectory's *global variance* (its
variance over the utterance) match the GV the training utterances have. We use a closed form of
that per marker group (``nsa.markers.MARKER_GROUPS``): each group's slow motion (below a
Gaussian low-pass) is scaled about the clip's mean by one gain so that the group's variance
matches the target; the mean and the timing are kept.

- The target is the mean over the model's training takes of each take's group variance (the
  per-take variance, not the pooled variance of all frames, which would add the spread between
  takes).
- Gains are >= 1 (a clip that already moves as much as the data is left alone) and capped
  (``MAX_GAIN``) so the near-still synthesis of a quiet clip is not blown up into noise.
- Frame-to-frame jitter above the low-pass (a soft average of training frames flickers between
  candidates) is dropped by default (``fast = 0``): scaling it would add velocity error without
  adding motion. Toda & Tokuda keep the trajectory smooth through delta features; the low-pass
  is the closed-form stand-in.

Needs the whole clip (its variance): offline synthesis only. Pure functions of arrays.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from scipy.ndimage import gaussian_filter1d

from nsa.errors import InputError
from nsa.markers import EXPRESSIVE_GROUPS, MARKER_GROUPS, MARKER_NAMES

#: Largest gain applied to any group.
MAX_GAIN = 3.0
#: Low-pass (σ, frames) separating the motion GV scales from the jitter it drops.
SMOOTH_SIGMA = 2.0


def _check(X: np.ndarray, names: Sequence[str]) -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 3 or X.shape[1:] != (len(names), 3):
        raise InputError(f"expected markers (T, {len(names)}, 3), got {X.shape}", field="markers")
    return X


def present_groups(groups: Mapping[str, tuple[str, ...]], names: Sequence[str]
                   ) -> dict[str, list[int]]:
    """Each group's markers among ``names`` (a reduced marker set), as indices into ``names``;
    a group with none of them is left out."""
    pos = {n: i for i, n in enumerate(names)}
    out = {g: [pos[n] for n in members if n in pos] for g, members in groups.items()}
    return {g: idx for g, idx in out.items() if idx}


def group_variance(X: np.ndarray, groups: Mapping[str, tuple[str, ...]] = MARKER_GROUPS,
                   names: Sequence[str] = MARKER_NAMES) -> dict[str, float]:
    """Variance of markers ``X`` (T, M, 3) mm (the ``names``: default the canonical 30) over the
    clip, per marker group: the mean over the group's markers of the summed x/y/z variance (mm²)."""
    per_marker = _check(X, names).var(axis=0).sum(axis=-1)
    return {g: float(per_marker[idx].mean()) for g, idx in present_groups(groups, names).items()}


def group_target(takes: Sequence[np.ndarray], groups: Mapping[str, tuple[str, ...]] = MARKER_GROUPS,
                 names: Sequence[str] = MARKER_NAMES) -> dict[str, float]:
    """The GV to match per group: the mean over training takes (each (T, M, 3) mm) of
    :func:`group_variance`."""
    if not len(takes):
        raise InputError("a GV target needs at least one training take", field="takes")
    per = [group_variance(x, groups, names) for x in takes]
    return {g: float(np.mean([p[g] for p in per])) for g in per[0]}


def compensate(X: np.ndarray, target: Mapping[str, float],
               groups: Mapping[str, tuple[str, ...]] | None = None, *, max_gain: float = MAX_GAIN,
               sigma: float = SMOOTH_SIGMA, fast: float = 0.0, names: Sequence[str] = MARKER_NAMES
               ) -> np.ndarray:
    """Markers ``X`` (T, M, 3) (the ``names``) with each group's slow motion scaled so that the
    group's GV matches ``target`` (one gain per group, in [1, max_gain]); ``fast`` keeps that
    fraction of the jitter above the low-pass. Markers in no group (by default the skull's) are
    unchanged."""
    X = _check(X, names)
    if len(X) < 2:
        return X.copy()
    groups = EXPRESSIVE_GROUPS if groups is None else groups
    m = X.mean(axis=0)
    slow = gaussian_filter1d(X, sigma, axis=0, mode="nearest") if sigma > 0 else X
    dev, jitter = slow - m, fast * (X - slow)
    out = X.copy()
    for g, idx in present_groups(groups, names).items():
        v_slow = float(dev[:, idx].var(axis=0).sum(-1).mean())
        v_jit = float(jitter[:, idx].var(axis=0).sum(-1).mean())
        # Var(m + gain·dev + jitter) ≈ gain²·var(dev) + var(jitter): the cross term is small
        want = max(float(target[g]) - v_jit, 0.0)
        gain = float(np.clip(np.sqrt(want / v_slow), 1.0, max_gain)) if v_slow > 0 else 1.0
        out[:, idx] = m[idx] + gain * dev[:, idx] + jitter[:, idx]
    return out
