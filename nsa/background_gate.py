"""A background gate: "is this event the room's background rather than one person's vocalisation?"

A sound starting is an event: babble rising after a quiet start, or a young floor under a café,
starts one under any detector (docs/results/real_voices.md "Session 31: L"), and the default
classifier, which knows four actions, animates it (session 30's clip: a 9.75 s cry). What is
missing is that the event's content says "background". This gate reads how a background is
BUILT, not what it sounds like, from the front-end frames alone (column 0 the floor-relative
log energy, then the cepstra):

* **No arc, no pauses.** One person's laugh, cry, sneeze or yawn rises out of the floor and falls
  back: calls with breaths between, one burst, one arc. The room's babble (many talkers summed)
  or noise holds its level: its envelope's depth (the spread of the 10th-90th percentiles), its
  share of frames far under its peak, its rise over its first and last frames are small.
* **A long-term spectrum that does not move.** Summed talkers or a fan average to one spectrum:
  the cepstra averaged over 0.25 s windows barely change from window to window (relative to the
  frame-to-frame spread), while a voice's windows differ (a call, a breath, the yawn's arc).
* **Flat syllabic modulation.** N talkers fill in each other's syllable gaps: the action
  classifier's dynamic statistics (``nsa.speech_gate.dynamic_clip_stats``: the envelope, its
  modulation spectrum, the cepstra's and deltas' spread, the spectral flux), level-independent.
  Not the speech gate's nuclei and periodicity (``speech_features``' own part, session 32's gate):
  they cost four fifths of an event's features (a pure-Python peak finder) and, on the design
  data, gated what this gate gates without them (docs/results/real_voices.md "Session 33: L").

A logistic regression on these (``BackgroundGate``: ``nsa.speech_gate.SpeechGate``'s fit), trained
on generated backgrounds only (``nsa.corpus.backgrounds``: channel babble of 3-16 talkers, voiced
multi-talker babble, coloured noise, hum, mixtures, through the channel model, -70..-20 dBFS)
against the voice world's targets, with and without a background mixed in at 5-35 dB SNR (a laugh
in a café must still animate) and one onset prefix of each (the live path asks growing events). The
threshold is split-conformal (``nsa.conformal.conformal_limit``) on the targets' speaker-grouped
out-of-fold scores, label-conditional per action (Mondrian; each action's limit at ``alpha``,
``limits_``; ``limit_`` the largest): an event the classifier calls action ``a`` is gated when its
score passes ``a``'s limit, so a new target of action ``a`` that the classifier names is gated
with probability at most ``alpha`` (a misnamed one meets another action's limit). Why per action:
a yawn's held vowel, 1-4 s into it, is the most background-like of the targets (its limit 3.3 on
the design data, the other actions' 1.6-2.3), and one limit for all would let babble that the
classifier calls a cry through (real_voices.md "Session 32: L").

Not the cough-and-sigh gate's design (docs/results/classifier_open_set.md: a non-target
vocalisation is built like a target, so its limits were set by the closest pair and still
gated real targets): a background is not a vocalisation; the gate asks a coarser question,
on long events only (``MIN_SPAN_S``: an event shorter than that is never gated, ``eligible``).
Opt-in (config/live.toml ``[select] background_gate``); an ``ActionClassifier`` that carries one
(``background_gate_``) calls a gated event ``other``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Self

import numpy as np

from nsa.errors import InputError, ModelFileError
from nsa.speech_gate import SpeechGate, dynamic_clip_stats

BACKGROUND_GATE_VERSION = 2  # bump whenever the features or the decision change
FEATURE_NAMES = ("log_span_s", "depth_db", "p10_under_peak_db", "p50_under_peak_db", "share_20db_under_peak",
                 "share_10db_under_peak", "edge_rise_db", "floor_p10_db", "window_cepstral_change",
                 "window_energy_change_db", "window_cepstral_spread", "within_window_cepstral_spread",
                 "energy_jitter_db", "onset_rise_db")  # then the cepstra's means (c1..), then dynamic_clip_stats
MIN_SPAN_S = 0.5      # shorter events are never background to this gate (a sneeze's burst, a first revision)
WINDOW_S = 0.25       # the long-term spectrum's windows
EDGE_S = 0.1          # the event's first and last frames
GATE_FORMAT = "nsa-background-gate"
_DB = 10.0 / np.log(10.0)


def background_features(A: np.ndarray, fps: float) -> np.ndarray:
    """``FEATURE_NAMES`` of one event's front-end frames ``A`` (T >= 3, D >= 7), then its cepstral
    means and ``nsa.speech_gate.dynamic_clip_stats`` (module docstring)."""
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] < 3 or A.shape[1] < 7 or not np.isfinite(A).all():
        raise InputError(f"expected finite front-end frames (T >= 3, D >= 7), got shape {A.shape}", field="frames")
    e = A[:, 0] * _DB
    C = A[:, 1:]
    peak = float(e.max())
    p10, p50, p90 = np.percentile(e, [10, 50, 90])
    k = max(1, int(round(EDGE_S * fps)))
    edge = peak - max(float(e[:k].mean()), float(e[-k:].mean()))  # how far the event rises over its ends
    w = max(2, int(round(WINDOW_S * fps)))
    n = len(A) // w
    step = float(np.median(np.linalg.norm(np.diff(C, axis=0), axis=1))) + 1e-9
    spread = float(np.linalg.norm(C.std(0))) + 1e-9
    if n >= 2:
        Cw = C[:n * w].reshape(n, w, -1).mean(1)
        ew = e[:n * w].reshape(n, w).mean(1)
        win_change = float(np.median(np.linalg.norm(np.diff(Cw, axis=0), axis=1))) / step
        win_energy = float(np.median(np.abs(np.diff(ew))))
        win_spread = float(np.linalg.norm(Cw.std(0))) / spread
    else:
        win_change = win_energy = win_spread = 0.0
    # a held vowel (a yawn's middle) barely moves inside a window; summed talkers' frames differ
    within = (float(np.mean(np.linalg.norm(C[:n * w].reshape(n, w, -1).std(1), axis=1))) if n >= 1
              else float(np.linalg.norm(C.std(0))))
    own = [np.log(len(A) / fps), p90 - p10, peak - p10, peak - p50, float(np.mean(e < peak - 20.0)),
           float(np.mean(e < peak - 10.0)), edge, p10, win_change, win_energy, win_spread, within,
           float(np.median(np.abs(np.diff(e)))), peak - float(e[:k].mean())]
    # the long-term spectrum itself (a voice's formants against the room's average spectrum): the
    # channel model's microphones and rooms in training keep it from being a microphone's cue
    return np.concatenate([own, C.mean(0), dynamic_clip_stats(A, fps)])


class BackgroundGate(SpeechGate):
    """``SpeechGate``'s regression and conformal limit on ``background_features``; the gated side
    is the background, the limit conformal over the targets (per action with ``strata``); events
    shorter than ``min_span_s`` are never gated."""

    VERSION = BACKGROUND_GATE_VERSION
    PREFIX = "bggate_"
    WHAT = "background gate"
    SIDES = "background and target"
    N_OWN = len(FEATURE_NAMES)

    def __init__(self, fps: float = 60.0, alpha: float = 0.005, min_span_s: float = MIN_SPAN_S, c: float = 0.1):
        super().__init__(fps, alpha, min_span_s=min_span_s, min_nuclei=0, c=c)

    def features(self, A: np.ndarray) -> np.ndarray:
        return background_features(A, self.fps)

    def eligible(self, f: np.ndarray) -> bool:
        return float(np.exp(f[0])) >= self.min_span_s

    def is_background(self, A: np.ndarray, label: str | None = None) -> bool:
        """Whether event ``A``, which the classifier calls ``label``, is gated as the room's
        background: its score passes that action's limit (``limits_``, label-conditional; the
        largest, ``limit_``, for a label without one or None)."""
        if len(A) < 3:
            return False
        limit = getattr(self, "limits_", {}).get(label, self.limit_) if label is not None else self.limit_
        return self.score(A) > limit

    @classmethod
    def _from_meta(cls, meta: Mapping[str, Any]) -> Self:
        return cls(fps=float(meta["fps"]), alpha=float(meta["alpha"]), min_span_s=float(meta["min_span_s"]),
                   c=float(meta["c"]))

    def save(self, path: str | Path) -> Path:
        """One artefact file (``nsa.io.arrayfile``), atomic."""
        from nsa.io.arrayfile import save_arrays

        arrays, meta = self.to_record()
        meta = {**meta, "limits": dict(getattr(self, "limits_", {}))}
        return save_arrays(Path(path).with_suffix(".npz"), GATE_FORMAT, BACKGROUND_GATE_VERSION, arrays, meta)

    @classmethod
    def load(cls, path: str | Path) -> BackgroundGate:
        """The inverse of ``save``; a missing or malformed file is a ModelFileError naming it."""
        from nsa.io.arrayfile import load_arrays

        path = Path(path).with_suffix(".npz")
        if not path.is_file():
            raise ModelFileError("no such background gate file", path=path)
        meta, arrays = load_arrays(path, GATE_FORMAT, BACKGROUND_GATE_VERSION, what="background gate file")
        gate = cls.from_record(meta, arrays, path)
        try:
            gate.limits_ = {str(a): float(v) for a, v in dict(meta.get("limits", {})).items()}
        except (TypeError, ValueError) as e:
            raise ModelFileError(f"malformed background gate limits: {e}", path=path, field="limits") from e
        return gate
