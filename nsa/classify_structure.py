"""Event-structure statistics for the classifier's open-set check: how an event is built in time
around its loudest release, from the front end's frames (column 0 the band energy above the
tracked floor, natural log; ``nsa.features``), beside ``nsa.classify_features``' summary.

Phonetics says what tells a sneeze from a cough or a sigh (docs/results/classifier_open_set.md,
session 6): a sneeze is an (often audible) deep inspiration, a brief closure, then one explosive
release with a long turbulent tail; a cough is an explosive release with little or no audible
inspiration before it, short (0.2-0.5 s), often in bouts of 2-4 at similar spacing; a sigh is a
slow breath in and a long breathy exhale with no burst. So, around the loudest frame:

* the release: its rise time (from 20 dB below the peak), and the time the level takes to fall
  15 dB after it (the tail), their log ratio, and the fraction of the event after the peak;
* what precedes it: the level (90 % quantile) and the active fraction (within 30 dB of the peak)
  of the 1.5 s before the rise, and the energy before the rise relative to the energy from it on;
* bursts: the number of peaks within 15 dB of the loudest, each standing 6 dB above the dips
  around it (at least 80 ms apart), their rate over the event, and the spread and mean of their
  spacing (a bout's regularity);
* the tail's spectral steadiness: the cepstral flux (norm of the regression delta of columns 1..)
  in the tail relative to that in the rise (turbulence is steady, a voiced closing phase is not).

Every level is relative to the event's own peak and every column beyond 0 is a cepstrum, so a
gain (a constant added to column 0) changes nothing. ``STRUCTURE_VERSION`` names this definition;
classifier files that use it record it.
"""

from __future__ import annotations

import numpy as np

from nsa.classify_features import _delta   # the same regression deltas as the clip statistics
from nsa.errors import InputError

STRUCTURE_VERSION = 1
STRUCTURE_NAMES = ("log_rise_s", "log_tail_s", "log_tail_over_rise", "after_peak_fraction",
                   "pre_level_db", "pre_active_fraction", "pre_energy_db",
                   "log_bursts", "burst_rate", "burst_spacing_cv", "log_burst_spacing_s", "tail_flux_ratio")
_DB = 10.0 / np.log(10.0)   # natural-log energy -> dB
PRE_S = 1.5                 # how far before the release an inspiration is looked for
RISE_DB, TAIL_DB, ACTIVE_DB = 20.0, 15.0, 30.0
BURST_DB, BURST_PROMINENCE_DB, BURST_GAP_S = 15.0, 6.0, 0.08


def structure_features(A: np.ndarray, fps: float = 60.0) -> np.ndarray:
    """``STRUCTURE_NAMES`` of one event from its MFCCs ``(T >= 3, D >= 2)`` (module docstring)."""
    from scipy.signal import find_peaks

    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] < 3 or A.shape[1] < 2 or not np.isfinite(A).all():
        raise InputError(f"expected finite MFCCs (T >= 3, D >= 2), got shape {A.shape}", field="features")
    if not fps > 0:
        raise InputError(f"fps must be > 0, got {fps}", field="fps")
    # relative to the loudest frame before anything else, and rounded, so that a gain cannot
    # break a tie between two equally loud frames by a last-bit difference
    r = (A[:, 0] - A[:, 0].max()) * _DB
    e = np.convolve(r, np.ones(3) / 3, mode="same")
    e[0], e[-1] = r[0], r[-1]   # no zero padding at the edges
    e = np.round(e, 6)
    ipk = int(np.argmax(e))
    rel = e - e[ipk]
    below = np.flatnonzero(rel[:ipk] <= -RISE_DB)
    onset = int(below[-1]) + 1 if len(below) else 0
    after = np.flatnonzero(rel[ipk:] <= -TAIL_DB)
    tail_end = ipk + (int(after[0]) if len(after) else len(e) - 1 - ipk)
    rise_s = (ipk - onset + 1) / fps
    tail_s = (tail_end - ipk + 1) / fps
    act = np.flatnonzero(rel > -ACTIVE_DB)
    span = act[-1] - act[0] + 1
    after_peak = (act[-1] - ipk) / span
    pre = rel[max(0, onset - int(round(PRE_S * fps))):onset]
    pre_level = float(np.percentile(pre, 90)) if len(pre) else -ACTIVE_DB * 2
    pre_active = float(np.mean(pre > -ACTIVE_DB)) if len(pre) else 0.0
    lin = 10.0 ** (rel / 10.0)
    pre_energy = 10.0 * np.log10((lin[:onset].sum() + 1e-6) / lin[onset:].sum())
    peaks, _ = find_peaks(e, height=e[ipk] - BURST_DB, prominence=BURST_PROMINENCE_DB,
                          distance=max(1, int(round(BURST_GAP_S * fps))))
    n_bursts = max(1, len(peaks))
    gaps = np.diff(peaks) / fps
    spacing_cv = float(gaps.std() / gaps.mean()) if len(gaps) >= 2 else 0.0
    spacing = float(gaps.mean()) if len(gaps) else 0.0
    flux = np.linalg.norm(_delta(A)[:, 1:], axis=1)
    tail_flux = flux[ipk:tail_end + 1].mean()
    rise_flux = flux[onset:ipk + 1].mean()
    return np.array([np.log(rise_s), np.log(tail_s), np.log(tail_s / rise_s), after_peak,
                     max(pre_level, -2 * ACTIVE_DB), pre_active, max(pre_energy, -60.0),
                     np.log(n_bursts), n_bursts / (span / fps), spacing_cv, np.log1p(spacing),
                     np.log((tail_flux + 1e-6) / (rise_flux + 1e-6))])
