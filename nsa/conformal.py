"""The split-conformal threshold, shared by the classifier's open set (``nsa.classify``) and the
speech gate (``nsa.speech_gate``)."""

from __future__ import annotations

import numpy as np

from nsa.errors import InputError


def conformal_limit(scores: np.ndarray, alpha: float) -> float:
    """The split-conformal threshold of calibration ``scores`` (Vovk et al. 2005; Angelopoulos &
    Bates 2021): their ceil((n + 1)(1 - alpha))-th smallest, +inf when that exceeds n. For a new
    score exchangeable with them, P(new > limit) <= alpha (and > alpha - 1/(n + 1) without ties),
    whatever their distribution: a per-class ``np.quantile`` of 10 clips at alpha 0.1 rejects ~17 %."""
    s = np.asarray(scores, dtype=float).ravel()
    if not 0.0 < alpha < 1.0:
        raise InputError(f"conformal alpha must be in (0, 1), got {alpha}", field="max_false_reject")
    if not len(s) or np.isnan(s).any():
        raise InputError(f"conformal calibration needs scores without NaN, got {len(s)} "
                         f"({int(np.isnan(s).sum())} NaN)", field="scores")
    k = int(np.ceil((len(s) + 1) * (1.0 - alpha)))
    return float(np.sort(s)[k - 1]) if k <= len(s) else float("inf")
