"""The audio-only action classifier: laugh / cry / sneeze / yawn / other from one event's MFCCs.

Event-level statistics of the front end's frames (``nsa.classify_features``: cepstral summary,
envelope, rhythm, modulation spectrum and dynamics). Shrinkage LDA (scikit-learn) fits it; the
fitted model is a standardisation plus a linear softmax, stored as plain arrays, so loading needs
neither pickle nor sklearn.

Open set: the background class ``other`` is trained on whatever non-target sound is given (a
labelled folder's non-action sub-folders, a user's ``--other`` folders, and generated sounds,
``nsa.corpus.other_sounds``). Those are unlike each other (a cough, a sigh, music), and one
Gaussian per class (LDA) fits a mixture badly, so each source of ``other`` with at least
``MIN_COMPONENT`` clips is a **component** of its own (``components_``, mapped to their class by
``member_``); a class's probability is that of its best component (``class_log_proba``; on the
real nonverbal clips, speaker-disjoint CV 0.82 -> 0.85 from this alone,
docs/results/detect_nonverbal_cv.md).
``fit`` then calibrates on held-out inner folds (speaker-disjoint when ``groups`` are given): a
softmax **temperature** fitted by maximum likelihood on the out-of-fold scores, a **confidence
floor** ``reject_below_`` (an event whose most probable action has a calibrated probability below
it is ``other``; the ``max_false_reject`` quantile of the out-of-fold confidences of the target
clips, at most ``MAX_FLOOR``) and a **distance check** ``reject_distance_``: an event whose
features lie further from every action's mean than the (1 - ``max_false_reject``) quantile of
the out-of-fold target clips (Mahalanobis, pooled within-component covariance, Ledoit-Wolf) is
``other`` whatever the softmax says: a linear softmax is confident far from all its training
data, which is where unheard sounds (music, speech) fall. ``max_false_reject=0`` turns both off.
Opt-in (session 20, docs/results/classifier_open_set.md "Session 6"): ``structure_check`` q > 0
adds a **class-conditional structure check**: per action a Gaussian (Ledoit-Wolf) of the event's
structure (``nsa.classify_structure``: release, what precedes it, bursts, tail), and per action the
(1 - q) quantile of the inner-fold distances of its own clips; an event assigned an action whose
limit it exceeds is ``other`` (the distance check asks "near any action?", this one "does it look
like the action it is called?"). ``structure_block`` appends the same statistics to the features.
Opt-in (session 21, ``calibration="conformal"``, same section "Session 7"): the per-check limits
above are each a quantile of their own, per action of 10-23 clips, and add up; instead one
**split-conformal** limit (``conformal_limit``) on one combined score of the pooled inner-fold
target clips of every action: per check its score (the top action's log-odds against, the
distance, with ``structure_score`` the structure distance to the assigned action over that
action's median, ``class_normalised``), each on a log scale standardised by the calibration
clips' median and IQR (``robust_location_scale``), combined by the max; a clip the inner argmax
calls ``other`` counts as rejected, so ``max_false_reject`` is the budget of all false
rejections together, with a finite-sample guarantee for exchangeable clips.
Training data is a folder of clips, one sub-folder per label (``scan_folder``).
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nsa.classify_features import CLIP_FEATURES_VERSION, clip_feature_count, clip_features
from nsa.classify_structure import STRUCTURE_NAMES, STRUCTURE_VERSION, structure_features
from nsa.background_gate import BackgroundGate
from nsa.conformal import conformal_limit
from nsa.errors import InputError, ModelFileError
from nsa.features import MfccConfig, check_front_end, front_end_record, mfcc
from nsa.hmm.takes import features_config
from nsa.io.audio import READ_SUFFIXES, load_audio
from nsa.io.arrayfile import load_arrays, read_kind, save_arrays
from nsa.markers import ACTIONS
from nsa.nontarget_gate import NontargetGate
from nsa.speech_gate import SpeechGate

log = logging.getLogger(__name__)

__all__ = ["CLASSES", "CLIP_FEATURES_VERSION", "ActionClassifier", "Clip", "clip_features",
           "clip_mfcc", "generated_other", "scan_folder", "scan_other_folder", "train_from_folder", "user_other_clips"]

CLASSES: tuple[str, ...] = (*ACTIONS, "other")
FORMAT = "nsa-action-classifier"
FORMAT_VERSION = 2        # 1 was an .npz + .json pair
_ARRAYS = ("mean", "scale", "coef", "intercept", "member", "centroids", "precision")
_STRUCTURE_ARRAYS = ("s_mean", "s_scale", "s_centroids", "s_precision", "s_limit")  # with structure_check only
CONFORMAL_CHECKS = ("confidence", "distance", "structure")  # the scores of calibration="conformal"
CALIBRATIONS = ("per_check", "conformal")
AUDIO_EXTS = READ_SUFFIXES  # what load_audio reads (nsa.io.audio)
# The confidence floor never exceeds an even chance: on well-separated training data the
# quantile approaches 1 and would reject confident decisions on new audio.
MAX_FLOOR = 0.5
MIN_COMPONENT = 3   # clips a source of `other` needs to be a component of its own


# --- the classifier ------------------------------------------------------------------------------
def log_softmax(z: np.ndarray) -> np.ndarray:
    """Normalised log-probabilities along the last axis."""
    z = z - z.max(axis=-1, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=-1, keepdims=True))


def class_log_proba(component_log_proba: np.ndarray, member: np.ndarray, n_classes: int) -> np.ndarray:
    """Per class the log-probability of its most probable component (``member``: each
    component's class index), renormalised over the classes, along the last axis.

    The best component, not the sum: at a calibrated temperature of 5-9 the softmax is flat, and
    a sum would give a class of k components a prior of up to k times the others' that nothing
    in the data asked for (speaker-disjoint CV on the real nonverbal clips, seeds 0-4: 0.858
    with the best component, 0.849 with the sum)."""
    lp = np.asarray(component_log_proba, dtype=float)
    out = np.full((*lp.shape[:-1], n_classes), -np.inf)
    for c in range(n_classes):
        sel = lp[..., member == c]
        if sel.shape[-1]:
            out[..., c] = sel.max(axis=-1)
    return log_softmax(out)


def temperature_fit(logits: np.ndarray, y_index: np.ndarray, member: np.ndarray | None = None) -> float:
    """The softmax temperature minimising the negative log-likelihood of ``y_index`` under
    ``logits / T`` (temperature scaling, Guo et al. 2017), T in [0.05, 20]. With ``member``,
    ``logits`` are per component and ``y_index`` indexes classes (``class_log_proba``)."""
    from scipy.optimize import minimize_scalar

    rows = np.arange(len(y_index))

    def nll(log_t: float) -> float:
        lp = log_softmax(logits / np.exp(log_t))
        if member is not None:
            lp = class_log_proba(lp, member, int(member.max()) + 1)
        return float(-np.mean(lp[rows, y_index]))

    return float(np.exp(minimize_scalar(nll, bounds=(np.log(0.05), np.log(20.0)), method="bounded").x))


def expected_calibration_error(probs: np.ndarray, y_index: np.ndarray, n_bins: int = 10) -> tuple[float, list[dict[str, float]]]:
    """ECE of the top-class probabilities (equal-width bins) and the reliability table: per
    non-empty bin its range, count, mean confidence and accuracy."""
    conf = probs.max(axis=1)
    right = probs.argmax(axis=1) == y_index
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    which = np.clip(np.digitize(conf, edges[1:-1]), 0, n_bins - 1)
    table, ece = [], 0.0
    for b in range(n_bins):
        m = which == b
        if m.any():
            table.append({"lo": float(edges[b]), "hi": float(edges[b + 1]), "n": int(m.sum()),
                          "confidence": float(conf[m].mean()), "accuracy": float(right[m].mean())})
            ece += m.mean() * abs(conf[m].mean() - right[m].mean())
    return float(ece), table


def _component_labels(y: Sequence[str], sources: Sequence[str | None] | None) -> np.ndarray:
    """Each clip's component: its action, or ``other:<source>`` for a source of ``other`` with
    at least ``MIN_COMPONENT`` clips (the rest pool into ``other``)."""
    src = [None] * len(y) if sources is None else list(sources)
    comp = [lab if lab != "other" or s is None else f"other:{s}" for lab, s in zip(y, src)]
    counts = {c: comp.count(c) for c in set(comp)}
    return np.array([c if counts[c] >= MIN_COMPONENT or not c.startswith("other:") else "other" for c in comp])


def _pooled_precision(Z: np.ndarray, comp: np.ndarray, actions: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """(action means, Ledoit-Wolf precision of the pooled within-component residuals: every
    component's, as the LDA pools them) of standardised rows ``Z``."""
    from sklearn.covariance import LedoitWolf

    R = np.vstack([Z[comp == c] - Z[comp == c].mean(0) for c in sorted(set(comp.tolist()))])
    return np.stack([Z[comp == a].mean(0) for a in actions]), LedoitWolf().fit(R).precision_


def _min_distance(Z: np.ndarray, centroids: np.ndarray, precision: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance of each row of ``Z`` to its nearest centroid, per dimension."""
    d = np.stack([np.einsum("ij,jk,ik->i", Z - m, precision, Z - m) for m in centroids], axis=1)
    return d.min(axis=1) / Z.shape[1]


def _standardiser(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean, spread) of the rows ``F``; a constant column's spread is 1."""
    scale = F.std(0)
    scale[scale < 1e-9] = 1.0
    return F.mean(0), scale


def _class_gaussians(S: np.ndarray, y: np.ndarray, actions: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """(means, Ledoit-Wolf precisions) of the rows ``S`` of each of ``actions``, each its own
    covariance (a sneeze's structure is tight where a laugh's varies; pooling would hide it)."""
    from sklearn.covariance import LedoitWolf

    means, precs = [], []
    for a in actions:
        R = S[y == a]
        if len(R) < 2:
            raise InputError(f"structure check: {len(R)} clips of {a!r}, need at least 2", field="labels")
        means.append(R.mean(0))
        precs.append(LedoitWolf().fit(R).precision_)
    return np.stack(means), np.stack(precs)


def _class_distances(S: np.ndarray, means: np.ndarray, precisions: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance per dimension of each row of ``S`` to each class's Gaussian ``(n, k)``."""
    return np.stack([np.einsum("ij,jk,ik->i", S - m, P, S - m) for m, P in zip(means, precisions)], axis=1) / S.shape[1]


# --- conformal calibration of the open set (session 21) -------------------------------------------
def robust_location_scale(v: np.ndarray) -> tuple[float, float]:
    """(median, IQR / 1.349) of ``v``: a normal's (mean, sd), unmoved by the tail the open set
    cares about; a degenerate spread falls back to the standard deviation, then 1."""
    v = np.asarray(v, dtype=float)
    if not len(v):
        return 0.0, 1.0
    q1, med, q3 = np.quantile(v, [0.25, 0.5, 0.75])
    scale = (q3 - q1) / 1.349
    if not scale > 1e-9:
        scale = float(v.std()) if v.std() > 1e-9 else 1.0
    return float(med), float(scale)


def confidence_score(p_action: np.ndarray | float) -> np.ndarray:
    """The confidence check's score of the top action's probability: its log-odds against, so
    a doubt grows without bound where 1 - p does not."""
    p = np.clip(np.asarray(p_action, dtype=float), 1e-12, 1 - 1e-12)
    return np.log1p(-p) - np.log(p)


def class_normalised(scores: np.ndarray, classes: np.ndarray, min_class: int = 3) -> tuple[np.ndarray, dict[Any, float]]:
    """``scores`` divided by their class's median (each calibration score by the median of its
    class's *other* scores, as a new one would be; a class of fewer than ``min_class`` by the
    pooled median), and the per-class medians of all its scores (what a new score is divided by).
    One pooled threshold then serves classes of different spreads."""
    s = np.asarray(scores, dtype=float)
    c = np.asarray(classes)
    pooled = float(np.median(s)) if len(s) else 1.0
    norm, out = {}, np.empty(len(s))
    for k in sorted(set(c.tolist()), key=str):
        idx = np.flatnonzero(c == k)
        norm[k] = float(np.median(s[idx])) if len(idx) >= min_class else pooled
        for i in idx:
            rest = np.delete(s[idx], np.flatnonzero(idx == i))
            out[i] = s[i] / max(float(np.median(rest)) if len(rest) >= min_class - 1 else pooled, 1e-12)
    return out, {k: max(v, 1e-12) for k, v in norm.items()}


class ActionClassifier:
    """Standardised event features -> shrinkage LDA over components -> linear softmax over
    ``classes_`` at a calibrated temperature, with an open-set confidence floor and distance
    check (module docstring)."""

    speech_gate_: SpeechGate | None = None  # ``with_speech_gate``
    nontarget_gate_: NontargetGate | None = None  # ``with_nontarget_gate``
    background_gate_: BackgroundGate | None = None  # ``with_background_gate`` (not in the file: opt-in, attached)

    def __init__(self, fps: float = 60.0, sr: int = 48000, active_db: float = 30.0,
                 shrinkage: float | str = "auto", features: MfccConfig | None = None,
                 calibrate: bool = True, max_false_reject: float = 0.1, inner_folds: int = 5,
                 structure_check: float = 0.0, structure_block: bool = False,
                 calibration: str = "per_check", structure_score: bool = False):
        self.fps = float(fps)
        self.sr = int(sr)
        self.active_db = float(active_db)
        self.shrinkage = shrinkage
        self.features = features or default_features()
        self.calibrate = bool(calibrate)
        self.max_false_reject = float(max_false_reject)
        self.inner_folds = int(inner_folds)
        if not 0.0 <= structure_check < 1.0:
            raise InputError(f"structure_check must be in [0, 1), got {structure_check}", field="structure_check")
        self.structure_check = float(structure_check)
        self.structure_block = bool(structure_block)
        if calibration not in CALIBRATIONS:
            raise InputError(f"calibration must be one of {CALIBRATIONS}, got {calibration!r}", field="calibration")
        if calibration == "conformal" and (structure_check > 0 or not 0.0 < max_false_reject < 1.0):
            raise InputError(f"conformal calibration takes the total budget max_false_reject in (0, 1) (got "
                             f"{max_false_reject}) and structure_score, not structure_check ({structure_check})",
                             field="calibration")
        if structure_score and calibration != "conformal":
            raise InputError("structure_score is a score of the conformal calibration: pass calibration='conformal'",
                             field="structure_score")
        self.calibration = calibration
        self.structure_score = bool(structure_score)

    @property
    def _uses_structure(self) -> bool:
        return self.structure_check > 0 or self.structure_score

    def _features(self, A: np.ndarray) -> np.ndarray:
        """The LDA's feature row of one event: the clip statistics (and the structure block)."""
        f = clip_features(A, self.fps, self.active_db)
        return np.concatenate([f, structure_features(A, self.fps)]) if self.structure_block else f

    def _check(self) -> None:
        if not hasattr(self, "coef_"):
            raise InputError("classifier is not fitted: call fit() or load()", field="classifier")

    def _fit_linear(self, F: np.ndarray, y: Sequence[str] | np.ndarray) -> tuple[tuple[str, ...], np.ndarray, np.ndarray,
                                                                     np.ndarray, np.ndarray]:
        """(components, mean, scale, coef, intercept) of an LDA on the feature rows ``F``
        labelled with their components ``y``."""
        from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

        mean, scale = _standardiser(F)
        lda = LinearDiscriminantAnalysis(solver="lsqr", shrinkage=self.shrinkage).fit((F - mean) / scale, list(y))
        classes = tuple(str(c) for c in lda.classes_)
        coef = np.atleast_2d(lda.coef_)
        intercept = np.atleast_1d(lda.intercept_)
        if len(classes) == 2:  # sklearn returns one row for two classes
            coef = np.vstack([-coef, coef]) / 2.0
            intercept = np.array([-intercept[0], intercept[0]]) / 2.0
        return classes, mean, scale, coef, intercept

    def _inner_scores(self, F: np.ndarray, comp: np.ndarray, groups: np.ndarray | None,
                      S: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Out-of-fold component logits, distances (``_min_distance``) and, with structure rows
        ``S``, each clip's structure distance to every action ``(n, actions)`` (NaN without) from
        inner folds (speaker-disjoint with ``groups``), or None when the data are too few to hold any out."""
        from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold

        counts = [int(np.sum(comp == c)) for c in self.components_]
        k = min(self.inner_folds, min(counts))
        if groups is not None:
            k = min(k, len(set(groups.tolist())))
        if k < 2:
            return None
        cv = (StratifiedGroupKFold(k, shuffle=True, random_state=0) if groups is not None
              else StratifiedKFold(k, shuffle=True, random_state=0))
        Z = np.full((len(comp), len(self.components_)), np.nan)
        dist = np.full(len(comp), np.nan)
        acts = [c for c in self.components_ if c in ACTIONS]
        sdist = np.full((len(comp), len(acts)), np.nan)
        for tr, te in cv.split(F, comp, groups):
            if min(int(np.sum(comp[tr] == c)) for c in self.components_) < 1 or len(tr) <= len(self.components_):
                return None  # a component missing from an inner training fold, or too few clips for a covariance
            _, mean, scale, coef, icpt = self._fit_linear(F[tr], comp[tr])
            Zte = (F[te] - mean) / scale
            Z[te] = Zte @ coef.T + icpt
            if acts:
                dist[te] = _min_distance(Zte, *_pooled_precision((F[tr] - mean) / scale, comp[tr], acts))
            if S is not None and acts:
                s_mean, s_scale = _standardiser(S[tr])
                gauss = _class_gaussians((S[tr] - s_mean) / s_scale, comp[tr], acts)
                sdist[te] = _class_distances((S[te] - s_mean) / s_scale, *gauss)
        return Z, dist, sdist

    def fit(self, X: Sequence[np.ndarray], y: Sequence[str], groups: Sequence[str] | None = None,
            sources: Sequence[str | None] | None = None) -> ActionClassifier:
        """``X``: MFCCs ``(T, D)`` of each clip; ``y``: its label (one of ``CLASSES``);
        ``groups``: its speaker, so the calibration's inner folds are speaker-disjoint;
        ``sources``: for ``other`` clips, where they come from (a folder or generated family
        name: one component each, module docstring; None: one ``other`` component)."""
        if len(X) != len(y) or (groups is not None and len(groups) != len(y)) \
                or (sources is not None and len(sources) != len(y)):
            raise InputError(f"{len(X)} clips but {len(y)} labels"
                             + ("" if groups is None else f" and {len(groups)} speakers"), field="labels")
        bad = sorted({lab for lab in y if lab not in CLASSES})
        if bad:
            raise InputError(f"unknown labels {bad}; expected some of {CLASSES}", field="labels")
        present = [c for c in CLASSES if c in set(y)]
        if len(present) < 2:
            raise InputError(f"need at least two classes to train, got {present}", field="labels")
        F = np.stack([self._features(a) for a in X])
        S = np.stack([structure_features(a, self.fps) for a in X]) if self._uses_structure else None
        comp = _component_labels(y, sources)
        self.components_, self.mean_, self.scale_, self.coef_, self.intercept_ = self._fit_linear(F, comp)
        self.classes_ = tuple(c for c in sorted(set(y)))
        self.member_ = np.array([self.classes_.index(c.split(":")[0]) for c in self.components_])
        acts = [c for c in self.components_ if c in ACTIONS]
        spread: tuple[np.ndarray, np.ndarray] = \
            _pooled_precision((F - self.mean_) / self.scale_, comp, acts) if acts \
            else (np.zeros((0, F.shape[1])), np.eye(F.shape[1]))
        self.centroids_, self.precision_ = spread
        self.n_train_ = len(y)
        self.temperature_, self.reject_below_, self.reject_distance_ = 1.0, 0.0, 0.0
        ya = np.asarray(y)
        self.s_actions_ = tuple(a for a in self.classes_ if a in ACTIONS) if S is not None else ()
        if S is not None:
            self.s_mean_, self.s_scale_ = _standardiser(S)
            self.s_centroids_, self.s_precision_ = _class_gaussians((S - self.s_mean_) / self.s_scale_, ya,
                                                                    self.s_actions_)
            self.s_limit_ = np.full(len(self.s_actions_), np.inf)
        inner = self._inner_scores(F, comp, None if groups is None else np.asarray(groups), S) if self.calibrate else None
        if S is not None and (inner is None or not np.isfinite(inner[2]).any()):
            raise InputError("the structure check needs held-out inner folds: too few clips or speakers per action",
                             field="structure_check")
        if inner is not None:
            Z, dist, sdist = inner
            yi = np.array([self.classes_.index(c) for c in ya])
            self.temperature_ = temperature_fit(Z, yi, self.member_)
            P = np.exp(class_log_proba(log_softmax(Z / self.temperature_), self.member_, len(self.classes_)))
            if self.calibration == "conformal":
                self._fit_conformal(P, dist, sdist, ya)
                return self
            for j, a in enumerate(self.s_actions_):
                own = sdist[ya == a, j]
                own = own[np.isfinite(own)]
                if len(own) >= 3:  # fewer: no limit (a quantile of 1-2 clips says nothing)
                    self.s_limit_[j] = float(np.quantile(own, 1.0 - self.structure_check))
            self.reject_below_ = self._floor(P, ya)
            is_target = np.isin(ya, ACTIONS) & np.isfinite(dist)
            if self.max_false_reject > 0 and is_target.any():
                self.reject_distance_ = float(np.quantile(dist[is_target], 1.0 - self.max_false_reject))
        elif self.calibration == "conformal":
            raise InputError("conformal calibration needs held-out inner folds: too few clips or speakers per class",
                             field="calibration")
        return self

    def _fit_conformal(self, P: np.ndarray, dist: np.ndarray, sdist: np.ndarray, y: np.ndarray) -> None:
        """One split-conformal limit ``c_limit_`` on one combined score of the inner-fold target
        clips (module docstring). Per check a score on a log scale: the top action's log-odds
        against (``confidence_score``), the log distance, and with ``structure_score`` the log
        structure distance to the assigned action over that action's median (``class_normalised``;
        the medians in ``s_limit_``); each standardised by the calibration clips' robust location
        and scale (``c_location_``, ``c_scale_``), combined by the max. A clip the inner argmax
        calls ``other`` scores +inf, so ``max_false_reject`` is the budget of all false rejections."""
        acts = [i for i, c in enumerate(self.classes_) if c in ACTIONS]
        cal = np.flatnonzero(np.isin(y, ACTIONS) & np.isfinite(dist))
        top = P[cal].argmax(axis=1)
        kept = np.isin(top, acts)  # the argmax says an action: the checks decide
        if not kept.any():
            raise InputError("conformal calibration needs held-out target clips the argmax calls an action",
                             field="calibration")
        cols = [confidence_score(P[cal][kept][:, acts].max(axis=1)), np.log(np.maximum(dist[cal][kept], 1e-12))]
        if self.s_actions_:
            assigned = np.array([self.s_actions_.index(self.classes_[t]) for t in top[kept]], dtype=int)
            sd = sdist[cal[kept], assigned]
            if not np.isfinite(sd).all():
                raise InputError("conformal calibration: a target clip without its structure distance", field="calibration")
            normed, norm = class_normalised(sd, assigned)
            cols.append(np.log(np.maximum(normed, 1e-12)))
            pooled = max(float(np.median(sd)), 1e-12)
            self.s_limit_ = np.array([norm.get(j, pooled) for j in range(len(self.s_actions_))])
        loc_scale = np.array([robust_location_scale(v) for v in cols])
        self.c_location_, self.c_scale_ = loc_scale[:, 0], loc_scale[:, 1]
        combined = np.full(len(cal), np.inf)
        combined[kept] = np.max([(v - m) / sc for v, m, sc in zip(cols, self.c_location_, self.c_scale_)], axis=0)
        self.c_limit_ = conformal_limit(combined, self.max_false_reject)
        self.reject_below_, self.reject_distance_ = 0.0, 0.0

    def conformal_score(self, p_action: float, distance: float | None, structure: np.ndarray | None,
                        action: str) -> float:
        """The combined open-set score of an event the argmax calls ``action`` with probability
        ``p_action`` (``_fit_conformal``): the max of its checks' standardised scores (a check
        without its input, e.g. the structure on the live path, is left out)."""
        raw = [float(confidence_score(p_action)), None if distance is None else float(np.log(max(distance, 1e-12)))]
        if self.structure_score and structure is not None and len(structure) and action in self.s_actions_:
            j = self.s_actions_.index(action)
            raw.append(float(np.log(max(structure[j] / self.s_limit_[j], 1e-12))))
        return max((r - m) / sc for r, m, sc in zip(raw, self.c_location_, self.c_scale_) if r is not None)

    def _floor(self, P: np.ndarray, y: np.ndarray) -> float:
        """The ``max_false_reject`` quantile of the target clips' best-action probability."""
        acts = [i for i, c in enumerate(self.classes_) if c in ACTIONS]
        is_target = np.isin(y, ACTIONS)
        if not acts or not is_target.any() or self.max_false_reject <= 0:
            return 0.0
        return min(MAX_FLOOR, float(np.quantile(P[is_target][:, acts].max(axis=1), self.max_false_reject)))

    def _z(self, A: np.ndarray) -> np.ndarray:
        self._check()
        return (self._features(A) - self.mean_) / self.scale_

    def structure_distances(self, A: np.ndarray) -> np.ndarray:
        """One event's structure distance to each of ``s_actions_`` (squared Mahalanobis per
        statistic; ``s_limit_`` the limits), empty without the structure check."""
        self._check()
        if not self.s_actions_:
            return np.zeros(0)
        s = (structure_features(A, self.fps) - self.s_mean_) / self.s_scale_
        return _class_distances(s[None], self.s_centroids_, self.s_precision_)[0]

    def open_set_scores(self, A: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """``(log_proba, distance, structure_distances)`` of one event: what ``decide`` takes."""
        z = self._z(A)
        return self._log_proba_z(z), self._distance_z(z), self.structure_distances(A)

    def log_proba(self, A: np.ndarray) -> np.ndarray:
        """Calibrated log-posterior over ``classes_`` for one event's MFCCs ``(T, D)``."""
        return self._log_proba_z(self._z(A))

    def distance(self, A: np.ndarray) -> float:
        """How far one event's features lie from the nearest action (squared Mahalanobis
        distance per feature; ``reject_distance_`` is the open-set limit)."""
        return self._distance_z(self._z(A))

    def log_proba_and_distance(self, A: np.ndarray) -> tuple[np.ndarray, float]:
        """``(log_proba(A), distance(A))`` from one computation of the event's clip features."""
        z = self._z(A)
        return self._log_proba_z(z), self._distance_z(z)

    def _log_proba_z(self, z: np.ndarray) -> np.ndarray:
        lp = log_softmax((self.coef_ @ z + self.intercept_) / self.temperature_)
        return class_log_proba(lp, self.member_, len(self.classes_))

    def _distance_z(self, z: np.ndarray) -> float:
        if not len(self.centroids_):
            return 0.0
        return float(_min_distance(z[None], self.centroids_, self.precision_)[0])

    def decide(self, log_proba: np.ndarray, distance: float | None = None,
               structure: np.ndarray | None = None) -> tuple[str, float]:
        """The open-set decision on a (possibly fused) log-posterior over ``classes_``: the most
        probable label, or ``other`` when that is an action below the confidence floor, the
        event's ``distance`` is beyond ``reject_distance_``, or its ``structure`` distance to
        that action (``structure_distances``) is beyond the action's ``s_limit_`` (its
        confidence then 1 - the action's probability); with ``calibration="conformal"``, when
        its ``conformal_score`` is beyond ``c_limit_`` instead."""
        p = np.exp(np.asarray(log_proba, dtype=float))
        i = int(np.argmax(p))
        label = self.classes_[i]
        if self.calibration == "conformal":
            if label in ACTIONS and self.conformal_score(float(p[i]), distance, structure, label) > self.c_limit_:
                return "other", float(1.0 - p[i])
            return label, float(p[i])
        far = distance is not None and self.reject_distance_ > 0 and distance > self.reject_distance_
        if structure is not None and label in self.s_actions_:
            j = self.s_actions_.index(label)
            far = far or bool(structure[j] > self.s_limit_[j])
        if label in ACTIONS and (p[i] < self.reject_below_ or far):
            return "other", float(1.0 - p[i])
        return label, float(p[i])

    def predict(self, A: np.ndarray) -> tuple[str, float]:
        """The open-set label of one event and its probability (``decide``, then ``gate``)."""
        return self.gate(A, *self.decide(*self.open_set_scores(A)))

    def with_speech_gate(self, gate: SpeechGate | None) -> ActionClassifier:
        """This classifier with ``gate`` (``nsa.speech_gate``; None: none) before its actions:
        ``gate`` and its file then carry it."""
        self.speech_gate_ = gate
        return self

    def with_nontarget_gate(self, gate: NontargetGate | None) -> ActionClassifier:
        """This classifier with ``gate`` (``nsa.nontarget_gate``: coughs and sighs; None: none)
        after its actions: ``gate`` and its file then carry it."""
        self.nontarget_gate_ = gate
        return self

    def with_background_gate(self, gate: BackgroundGate | None) -> ActionClassifier:
        """This classifier with ``gate`` (``nsa.background_gate``: the room's background; None:
        none) before its actions; opt-in (config/live.toml ``[select] background_gate``), so it is
        attached where the classifier is used and not written into the classifier's file."""
        self.background_gate_ = gate
        return self

    def gated_by(self, A: np.ndarray, label: str) -> str | None:
        """Which gate takes event ``A``, which ``decide`` called ``label``, for none of the actions:
        ``"speech"``, ``"background"`` or ``"cough"``/``"sigh"``; None when ``label`` is no action or
        no gate does."""
        if label not in ACTIONS:
            return None
        if self.speech_gate_ is not None and self.speech_gate_.is_speech(A):
            return "speech"
        if self.background_gate_ is not None and self.background_gate_.is_background(A, label):
            return "background"
        return self.nontarget_gate_.gated(A, label) if self.nontarget_gate_ is not None else None

    def gate(self, A: np.ndarray, label: str, confidence: float) -> tuple[str, float]:
        """``(label, confidence)`` of event ``A`` as ``decide`` gave it, or ``other`` (at 1 -
        that confidence, as ``decide`` rejects) when it is an action and a gate takes it
        (``gated_by``): the speech gate for a person talking, the background gate for the room,
        the cough-and-sigh gate for a cough or a sigh (asked about the action ``decide`` named)."""
        return self.gate_and_why(A, label, confidence)[:2]

    def gate_and_why(self, A: np.ndarray, label: str, confidence: float) -> tuple[str, float, str | None]:
        """``gate``'s ``(label, confidence)`` and the gate that called ``A`` ``other`` (``gated_by``)."""
        why = self.gated_by(A, label)
        return ("other", float(1.0 - confidence), why) if why is not None else (label, confidence, None)

    # -- files ------------------------------------------------------------------------------------
    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(arrays, metadata) of the fitted classifier: what its file holds, and what a file
        that embeds it (an enrolment profile) stores."""
        self._check()
        meta = {"classes": list(self.classes_), "components": list(self.components_), "fps": self.fps, "sr": self.sr,
                "active_db": self.active_db, "shrinkage": self.shrinkage,
                "features": front_end_record(self.features), "n_train": self.n_train_,
                "clip_features": CLIP_FEATURES_VERSION, "temperature": self.temperature_,
                "reject_below": self.reject_below_, "reject_distance": self.reject_distance_,
                "max_false_reject": self.max_false_reject, "structure_check": self.structure_check,
                "structure_block": self.structure_block, "structure_actions": list(self.s_actions_)}
        if self._uses_structure or self.structure_block:
            meta["structure_version"] = STRUCTURE_VERSION
        names = _ARRAYS + (_STRUCTURE_ARRAYS if self.s_actions_ else ())
        if self.calibration == "conformal":  # older readers see a per-check record with both checks off
            meta.update(calibration=self.calibration, structure_score=self.structure_score, conformal_limit=self.c_limit_,
                        conformal_location=self.c_location_.tolist(), conformal_scale=self.c_scale_.tolist())
        arrays = {k: getattr(self, f"{k}_") for k in names}
        if self.speech_gate_ is not None:  # older readers ignore it
            gate_arrays, meta["speech_gate"] = self.speech_gate_.to_record()
            arrays.update(gate_arrays)
        if self.nontarget_gate_ is not None:
            nt_arrays, meta["nontarget_gate"] = self.nontarget_gate_.to_record()
            arrays.update({f"nontarget_{k}": v for k, v in nt_arrays.items()})
        return arrays, meta

    @classmethod
    def from_arrays(cls, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray],
                    path: str | Path | None = None) -> ActionClassifier:
        """The inverse of ``to_arrays``; a malformed record is a ModelFileError naming ``path``."""
        missing = sorted(set(_ARRAYS) - set(arrays))
        if missing:
            raise ModelFileError(f"missing classifier arrays {missing}", path=path, field="arrays")
        features = check_front_end(meta.get("features"), path,  # another front end: refused
                                   "retrain it (nsa detect train DIR -o FILE)", meta.get("sr"), meta.get("fps"))
        if meta.get("clip_features") != CLIP_FEATURES_VERSION:
            raise ModelFileError(f"classifier of clip features {meta.get('clip_features', 1)}, this nsa computes "
                                 f"{CLIP_FEATURES_VERSION}: retrain it with `nsa detect train` (or re-enroll)",
                                 path=path, field="clip_features")
        try:
            clf = cls(fps=meta["fps"], sr=meta["sr"], active_db=meta["active_db"],
                      shrinkage=meta["shrinkage"], features=features,
                      structure_check=float(meta.get("structure_check", 0.0)),
                      structure_block=bool(meta.get("structure_block", False)),
                      calibration=str(meta.get("calibration", "per_check")),
                      max_false_reject=float(meta.get("max_false_reject", 0.1)),
                      structure_score=bool(meta.get("structure_score", False)))
            clf.s_actions_ = tuple(meta.get("structure_actions", ()))
            clf.classes_ = tuple(meta["classes"])
            clf.components_ = tuple(meta["components"])
            clf.n_train_ = int(meta["n_train"])
            clf.temperature_ = float(meta["temperature"])
            clf.reject_below_ = float(meta["reject_below"])
            clf.reject_distance_ = float(meta["reject_distance"])
            clf.max_false_reject = float(meta["max_false_reject"])
            if not (clf.temperature_ > 0 and np.isfinite(clf.temperature_) and 0 <= clf.reject_below_ <= 1
                    and 0 <= clf.reject_distance_ < np.inf):
                raise ValueError(f"temperature {clf.temperature_} / reject_below {clf.reject_below_} / "
                                 f"reject_distance {clf.reject_distance_} out of range")
        except (KeyError, TypeError, ValueError, OverflowError, InputError) as e:
            raise ModelFileError(f"malformed classifier record: {e}", path=path, field="classes") from e
        (clf.mean_, clf.scale_, clf.coef_, clf.intercept_, clf.member_, clf.centroids_,
         clf.precision_) = (np.asarray(arrays[k]) for k in _ARRAYS)
        d = clf.mean_.shape[0] if clf.mean_.ndim == 1 else -1
        m = len(clf.components_)
        n_act = sum(c in ACTIONS for c in clf.components_)
        shapes = {"mean": (clf.mean_, (d,)), "scale": (clf.scale_, (d,)),
                  "coef": (clf.coef_, (m, d)), "intercept": (clf.intercept_, (m,)), "member": (clf.member_, (m,)),
                  "centroids": (clf.centroids_, (n_act, d)), "precision": (clf.precision_, (d, d))}
        for name, (a, shape) in shapes.items():  # found by the content fuzz: 0-d and text arrays
            if a.shape != shape or a.dtype.kind not in "fiu" or not np.isfinite(a).all():
                raise ModelFileError(f"{name} shape {a.shape} ({a.dtype}) does not fit {m} components of "
                                     f"{len(clf.classes_)} classes x {d} features: expected finite numbers of "
                                     f"shape {shape}", path=path, field=name)
        # a file can record this version and still hold another definition's features (an
        # unshipped experiment's cache under the same number): its width says so
        width = clip_feature_count(features.numcep) + (len(STRUCTURE_NAMES) if clf.structure_block else 0)
        if d != width:
            raise ModelFileError(f"classifier of {d} features, this nsa computes {width} (clip features "
                                 f"{CLIP_FEATURES_VERSION}): retrain it with `nsa detect train` (or re-enroll)",
                                 path=path, field="mean")
        if set(clf.member_.tolist()) != set(range(len(clf.classes_))):
            raise ModelFileError(f"member {clf.member_.tolist()} does not map the components onto the "
                                 f"{len(clf.classes_)} classes", path=path, field="member")
        clf.member_ = clf.member_.astype(int)
        if clf._uses_structure or clf.structure_block:
            if meta.get("structure_version") != STRUCTURE_VERSION:
                raise ModelFileError(f"classifier of structure statistics {meta.get('structure_version')}, this nsa "
                                     f"computes {STRUCTURE_VERSION}: retrain it", path=path, field="structure_version")
        if clf.s_actions_:
            _load_structure(clf, arrays, path)
        if clf.calibration == "conformal":
            _load_conformal(clf, meta, path)
        if "speech_gate" in meta:
            if not isinstance(meta["speech_gate"], Mapping):
                raise ModelFileError("speech_gate record is not a mapping", path=path, field="speech_gate")
            clf.speech_gate_ = SpeechGate.from_record(meta["speech_gate"], arrays, path)
        if "nontarget_gate" in meta:
            if not isinstance(meta["nontarget_gate"], Mapping):
                raise ModelFileError("nontarget_gate record is not a mapping", path=path, field="nontarget_gate")
            clf.nontarget_gate_ = NontargetGate.from_record(
                meta["nontarget_gate"], {k[len("nontarget_"):]: v for k, v in arrays.items()
                                         if k.startswith("nontarget_")}, path)
        return clf

    def save(self, path: str | Path) -> Path:
        """One artefact file (``nsa.io.arrayfile``: arrays, metadata and their hashes), atomic."""
        arrays, meta = self.to_arrays()
        return save_arrays(Path(path).with_suffix(".npz"), FORMAT, FORMAT_VERSION, arrays, meta)

    @classmethod
    def load(cls, path: str | Path) -> ActionClassifier:
        path = Path(path).with_suffix(".npz")
        if not path.is_file():
            raise ModelFileError("no such classifier file (train one with `nsa detect train`)", path=path)
        if read_kind(path) is None and path.with_suffix(".json").is_file():
            raise ModelFileError("a classifier of format 1 (.npz + .json): retrain it with `nsa detect "
                                 "train`", path=path, field="format_version")
        meta, arrays = load_arrays(path, FORMAT, FORMAT_VERSION, required=_ARRAYS, what="classifier file")
        return cls.from_arrays(meta, arrays, path)


def _load_structure(clf: ActionClassifier, arrays: Mapping[str, np.ndarray], path: str | Path | None) -> None:
    """The structure check's arrays of a classifier record, checked against its actions."""
    missing = sorted(set(_STRUCTURE_ARRAYS) - set(arrays))
    if missing or not clf._uses_structure or not set(clf.s_actions_) <= set(clf.classes_):
        raise ModelFileError(f"structure check of actions {list(clf.s_actions_)} (q {clf.structure_check}) "
                             f"without its arrays {missing} or outside the classes", path=path, field="structure_actions")
    k, ds = len(clf.s_actions_), len(STRUCTURE_NAMES)
    shapes = {"s_mean": (ds,), "s_scale": (ds,), "s_centroids": (k, ds), "s_precision": (k, ds, ds), "s_limit": (k,)}
    for name, shape in shapes.items():
        a = np.asarray(arrays[name])
        ok = a.shape == shape and a.dtype.kind == "f" and (np.isfinite(a).all() if name != "s_limit"
                                                           else bool((a > 0).all() and not np.isnan(a).any()))
        if not ok:
            raise ModelFileError(f"{name} shape {a.shape} ({a.dtype}): expected finite numbers of shape {shape}",
                                 path=path, field=name)
        setattr(clf, f"{name}_", a)


def _load_conformal(clf: ActionClassifier, meta: Mapping[str, Any], path: str | Path | None) -> None:
    """The conformal calibration's limit and per-check location and scale of a classifier record."""
    n = 3 if clf.structure_score else 2
    try:
        limit = float(meta["conformal_limit"])
        loc = np.asarray(meta["conformal_location"], dtype=float)
        scale = np.asarray(meta["conformal_scale"], dtype=float)
    except (KeyError, TypeError, ValueError) as e:
        raise ModelFileError(f"conformal calibration without its limit, location and scale: {e}", path=path,
                             field="conformal_limit") from e
    if np.isnan(limit) or loc.shape != (n,) or scale.shape != (n,) or not np.isfinite(loc).all() \
            or not (np.isfinite(scale) & (scale > 0)).all():
        raise ModelFileError(f"conformal limit {limit}, location {loc.tolist()}, scale {scale.tolist()}: expected a "
                             f"number and {n} finite locations and positive scales ({', '.join(CONFORMAL_CHECKS[:n])})",
                             path=path, field="conformal_scale")
    clf.c_limit_, clf.c_location_, clf.c_scale_ = limit, loc, scale


def default_features() -> MfccConfig:
    """The bank's feature settings (config/model.toml), so one MFCC stream serves both."""
    return features_config()


# --- labelled folders ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Clip:
    path: Path
    label: str        # one of CLASSES
    source_label: str  # the folder name (cough, sigh, ... before mapping to "other")
    speaker: str


def scan_folder(folder: str | Path) -> list[Clip]:
    """Audio clips in a folder-per-label layout; labels outside ACTIONS become "other".

    Speakers come from ``manifest.csv`` (columns ``file``, ``speaker``) when present, else from
    the file name up to the first underscore.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a folder of labelled clips (expected DIR/<label>/*.wav)", path=folder)
    speakers: dict[str, str] = {}
    manifest = folder / "manifest.csv"
    if manifest.is_file():
        with manifest.open(newline="") as f:
            for row in csv.DictReader(f):
                if "file" in row and row.get("speaker"):
                    speakers[row["file"]] = row["speaker"]
    from nsa.io.audio_folders import audio_files, label_near_miss, near_miss_message

    clips = []
    for sub in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
        meant = label_near_miss(sub.name)
        if meant is not None:  # else yawns/ was trained as `other`: the classifier learnt to reject the user's yawns
            raise InputError(near_miss_message(sub.name, meant), path=sub)
        for p in audio_files(sub):
            rel = f"{sub.name}/{p.name}"
            label = sub.name if sub.name in ACTIONS else "other"
            clips.append(Clip(p, label, sub.name, speakers.get(rel, p.stem.split("_")[0])))
    if not clips:
        raise InputError("no audio clips found in <label>/ sub-folders", path=folder)
    if len({c.label for c in clips}) < 2:
        raise InputError("need clips of at least two labels", path=folder)
    return clips


def clip_mfcc(path: str | Path, sr: int = 48000, fps: float = 60.0,
              features: MfccConfig | None = None) -> np.ndarray:
    """One clip's MFCCs at ``sr``/``fps`` (a clip under 3 frames is an InputError)."""
    audio = load_audio(path, sr=sr)
    A = mfcc(audio.samples, audio.sr, fps, config=features or default_features())
    if A.shape[0] < 3:
        raise InputError(f"clip too short: {audio.duration:.3f} s; expected at least 3 motion frames "
                         f"({3 / fps:.3f} s)", path=path)
    return A


def scan_other_folder(folder: str | Path) -> list[Path]:
    """The audio clips (any depth) of a user's folder of non-target sounds (``--other DIR``)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a folder of 'other' clips (expected DIR/*.wav of sounds that are none of "
                         f"{', '.join(ACTIONS)})", path=folder)
    paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() in AUDIO_EXTS and p.is_file()
                   and not any(part.startswith(".") for part in p.relative_to(folder).parts))  # ._take.wav
    if not paths:
        raise InputError(f"no audio clips ({', '.join(AUDIO_EXTS)}) in this 'other' folder", path=folder)
    return paths


def generated_other(n_per_family: int, seed: int = 0, sr: int = 48000, fps: float = 60.0,
                    features: MfccConfig | None = None,
                    families: Sequence[str] | None = None, channel: bool = True) -> list[tuple[str, np.ndarray]]:
    """(family, MFCCs) of generated non-target sounds (``nsa.corpus.other_sounds``)."""
    from nsa.corpus.other_sounds import FAMILIES, other_sounds

    cfg = features or default_features()
    return [(fam, mfcc(x, sr, fps, config=cfg))
            for fam, x in other_sounds(n_per_family, seed, families or FAMILIES, sr, channel)]


# Clips of a label below which `nsa detect train` says so: the default classifier learns a user's action
# from as many (nsa.hmm.bank_classifier.MIN_CLIPS); one clip gives a component no covariance at all.
FEW_CLIPS = 3


def user_other_clips(other_dirs: Sequence[str | Path], taken: Sequence[Clip] = ()) -> list[Clip]:
    """The clips of each of ``other_dirs`` (a user's ``--other`` folders) as ``other``, one speaker
    per clip. A clip already among ``taken`` is not added again, said in a warning: ``--other
    DIR/other`` beside ``DIR`` (whose sub-folders that are no action are read as ``other``
    already) trained each of those clips twice."""
    seen = {c.path.resolve() for c in taken}
    out = []
    for d in other_dirs:
        paths = scan_other_folder(d)
        fresh = [p for p in paths if p.resolve() not in seen]
        if len(fresh) < len(paths):
            log.warning("%s: %d of its %d clips are already in the labelled folder (read as other there); "
                        "each is trained once", d, len(paths) - len(fresh), len(paths))
        seen |= {p.resolve() for p in fresh}
        out += [Clip(p, "other", f"user:{Path(d).name}", f"other:{Path(d).name}:{p.stem}") for p in fresh]
    return out


def train_from_folder(folder: str | Path, sr: int = 48000, fps: float = 60.0,
                      other_dirs: Sequence[str | Path] = (), n_generated: int = 0,
                      seed: int = 0) -> tuple[ActionClassifier, list[Clip]]:
    """A classifier fitted on every clip of a folder-per-label set plus the clips of each of
    ``other_dirs`` and ``n_generated`` generated sounds per family as ``other``; and the clips
    (the labelled folder's, then the other folders')."""
    clips = scan_folder(folder)
    clips += user_other_clips(other_dirs, clips)
    counts: dict[str, int] = {}
    for c in clips:
        counts[c.label] = counts.get(c.label, 0) + 1
    if few := {lab: n for lab, n in sorted(counts.items()) if n < FEW_CLIPS}:
        # else all a user saw was sklearn's "Only one sample available" from the covariance fits
        log.warning("%s: %s: a label is learnt from %d clips or more; record more of %s", folder,
                    ", ".join(f"{lab} {n} clip{'s' * (n != 1)}" for lab, n in few.items()), FEW_CLIPS,
                    " and ".join(few))
    clf = ActionClassifier(fps=fps, sr=sr)
    X = [clip_mfcc(c.path, sr, fps, clf.features) for c in clips]
    y = [c.label for c in clips]
    groups = [c.speaker for c in clips]
    sources = [c.source_label for c in clips]
    for i, (fam, A) in enumerate(generated_other(n_generated, seed, sr, fps, clf.features)):
        X.append(A)
        y.append("other")
        groups.append(f"generated:{fam}:{i}")
        sources.append(f"generated:{fam}")
    return clf.fit(X, y, groups, sources), clips
