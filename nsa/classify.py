"""The audio-only action classifier: laugh / cry / sneeze / yawn / other from one event's MFCCs.

Event-level statistics of the front end's frames (``nsa.classify_features``: cepstral summary,
envelope, rhythm and modulation spectrum). Shrinkage LDA (scikit-learn) fits it; the fitted model
is a standardisation plus a linear softmax, stored as plain arrays, so loading needs neither
pickle nor sklearn.

Open set: the background class ``other`` is trained on whatever non-target sound is given (a
labelled folder's non-action sub-folders, a user's ``--other`` folders, and generated sounds,
``nsa.corpus.other_sounds``). ``fit`` then calibrates on held-out inner folds (speaker-disjoint
when ``groups`` are given): a softmax **temperature** fitted by maximum likelihood on the
out-of-fold scores, and a **confidence floor** ``reject_below_``: an event whose most probable
action has a calibrated probability below it is ``other`` (``decide``); the floor is the
``max_false_reject`` quantile of the out-of-fold confidences of the target clips (at most
``MAX_FLOOR``).
Training data is a folder of clips, one sub-folder per label (``scan_folder``).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nsa.classify_features import CLIP_FEATURES_VERSION, clip_features
from nsa.errors import InputError, ModelFileError
from nsa.features import MfccConfig, check_front_end, front_end_record, mfcc
from nsa.hmm.takes import features_config
from nsa.io.audio import load_audio
from nsa.io.arrayfile import load_arrays, read_kind, save_arrays
from nsa.markers import ACTIONS

__all__ = ["CLASSES", "CLIP_FEATURES_VERSION", "ActionClassifier", "Clip", "clip_features",
           "clip_mfcc", "generated_other", "scan_folder", "scan_other_folder", "train_from_folder"]

CLASSES: tuple[str, ...] = (*ACTIONS, "other")
FORMAT = "nsa-action-classifier"
FORMAT_VERSION = 2        # 1 was an .npz + .json pair
_ARRAYS = ("mean", "scale", "coef", "intercept")
AUDIO_EXTS = (".wav", ".flac", ".ogg")
# The confidence floor never exceeds an even chance: on well-separated training data the
# quantile approaches 1 and would reject confident decisions on new audio.
MAX_FLOOR = 0.5


# --- the classifier ------------------------------------------------------------------------------
def log_softmax(z: np.ndarray) -> np.ndarray:
    """Normalised log-probabilities along the last axis."""
    z = z - z.max(axis=-1, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=-1, keepdims=True))


def temperature_fit(logits: np.ndarray, y_index: np.ndarray) -> float:
    """The softmax temperature minimising the negative log-likelihood of ``y_index`` under
    ``logits / T`` (temperature scaling, Guo et al. 2017), T in [0.05, 20]."""
    from scipy.optimize import minimize_scalar

    rows = np.arange(len(y_index))

    def nll(log_t: float) -> float:
        return float(-np.mean(log_softmax(logits / np.exp(log_t))[rows, y_index]))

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


class ActionClassifier:
    """Standardised event features -> shrinkage LDA -> linear softmax over ``classes_`` at a
    calibrated temperature, with an open-set confidence floor (module docstring)."""

    def __init__(self, fps: float = 60.0, sr: int = 48000, active_db: float = 30.0,
                 shrinkage: float | str = "auto", features: MfccConfig | None = None,
                 calibrate: bool = True, max_false_reject: float = 0.1, inner_folds: int = 5):
        self.fps = float(fps)
        self.sr = int(sr)
        self.active_db = float(active_db)
        self.shrinkage = shrinkage
        self.features = features or default_features()
        self.calibrate = bool(calibrate)
        self.max_false_reject = float(max_false_reject)
        self.inner_folds = int(inner_folds)

    def _check(self) -> None:
        if not hasattr(self, "coef_"):
            raise InputError("classifier is not fitted: call fit() or load()", field="classifier")

    def _fit_linear(self, F: np.ndarray, y: Sequence[str]) -> tuple[tuple[str, ...], np.ndarray, np.ndarray,
                                                                     np.ndarray, np.ndarray]:
        """(classes, mean, scale, coef, intercept) of an LDA on the feature rows ``F``."""
        from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

        mean = F.mean(0)
        scale = F.std(0)
        scale[scale < 1e-9] = 1.0
        lda = LinearDiscriminantAnalysis(solver="lsqr", shrinkage=self.shrinkage).fit((F - mean) / scale, list(y))
        classes = tuple(str(c) for c in lda.classes_)
        coef = np.atleast_2d(lda.coef_)
        intercept = np.atleast_1d(lda.intercept_)
        if len(classes) == 2:  # sklearn returns one row for two classes
            coef = np.vstack([-coef, coef]) / 2.0
            intercept = np.array([-intercept[0], intercept[0]]) / 2.0
        return classes, mean, scale, coef, intercept

    def _inner_logits(self, F: np.ndarray, y: np.ndarray, groups: np.ndarray | None) -> np.ndarray | None:
        """Out-of-fold logits over ``classes_`` from inner folds (speaker-disjoint with
        ``groups``), or None when the data are too few to hold any out."""
        from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold

        counts = [int(np.sum(y == c)) for c in self.classes_]
        k = min(self.inner_folds, min(counts))
        if groups is not None:
            k = min(k, len(set(groups.tolist())))
        if k < 2:
            return None
        cv = (StratifiedGroupKFold(k, shuffle=True, random_state=0) if groups is not None
              else StratifiedKFold(k, shuffle=True, random_state=0))
        Z = np.full((len(y), len(self.classes_)), np.nan)
        for tr, te in cv.split(F, y, groups):
            if min(int(np.sum(y[tr] == c)) for c in self.classes_) < 2 or len(tr) <= len(self.classes_):
                return None  # too few of a class in an inner training fold for a covariance
            classes, mean, scale, coef, icpt = self._fit_linear(F[tr], y[tr])
            Z[te] = ((F[te] - mean) / scale) @ coef.T + icpt
        return Z

    def fit(self, X: Sequence[np.ndarray], y: Sequence[str],
            groups: Sequence[str] | None = None) -> ActionClassifier:
        """``X``: MFCCs ``(T, D)`` of each clip; ``y``: its label (one of ``CLASSES``);
        ``groups``: its speaker, so the calibration's inner folds are speaker-disjoint."""
        if len(X) != len(y) or (groups is not None and len(groups) != len(y)):
            raise InputError(f"{len(X)} clips but {len(y)} labels"
                             + ("" if groups is None else f" and {len(groups)} speakers"), field="labels")
        bad = sorted({lab for lab in y if lab not in CLASSES})
        if bad:
            raise InputError(f"unknown labels {bad}; expected some of {CLASSES}", field="labels")
        present = [c for c in CLASSES if c in set(y)]
        if len(present) < 2:
            raise InputError(f"need at least two classes to train, got {present}", field="labels")
        F = np.stack([clip_features(a, self.fps, self.active_db) for a in X])
        self.classes_, self.mean_, self.scale_, self.coef_, self.intercept_ = self._fit_linear(F, y)
        self.n_train_ = len(y)
        self.temperature_, self.reject_below_ = 1.0, 0.0
        ya = np.asarray(y)
        Z = self._inner_logits(F, ya, None if groups is None else np.asarray(groups)) if self.calibrate else None
        if Z is not None:
            yi = np.array([self.classes_.index(c) for c in ya])
            self.temperature_ = temperature_fit(Z, yi)
            self.reject_below_ = self._floor(np.exp(log_softmax(Z / self.temperature_)), ya)
        return self

    def _floor(self, P: np.ndarray, y: np.ndarray) -> float:
        """The ``max_false_reject`` quantile of the target clips' best-action probability."""
        acts = [i for i, c in enumerate(self.classes_) if c in ACTIONS]
        is_target = np.isin(y, ACTIONS)
        if not acts or not is_target.any() or self.max_false_reject <= 0:
            return 0.0
        return min(MAX_FLOOR, float(np.quantile(P[is_target][:, acts].max(axis=1), self.max_false_reject)))

    def log_proba(self, A: np.ndarray) -> np.ndarray:
        """Calibrated log-posterior over ``classes_`` for one event's MFCCs ``(T, D)``."""
        self._check()
        z = (clip_features(A, self.fps, self.active_db) - self.mean_) / self.scale_
        return log_softmax((self.coef_ @ z + self.intercept_) / self.temperature_)

    def decide(self, log_proba: np.ndarray) -> tuple[str, float]:
        """The open-set decision on a (possibly fused) log-posterior over ``classes_``: the most
        probable label, or ``other`` when that is an action below the confidence floor (its
        confidence then 1 - the action's probability)."""
        p = np.exp(np.asarray(log_proba, dtype=float))
        i = int(np.argmax(p))
        label = self.classes_[i]
        if label in ACTIONS and p[i] < self.reject_below_:
            return "other", float(1.0 - p[i])
        return label, float(p[i])

    def predict(self, A: np.ndarray) -> tuple[str, float]:
        """The open-set label of one event and its probability (``decide``)."""
        return self.decide(self.log_proba(A))

    # -- files ------------------------------------------------------------------------------------
    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(arrays, metadata) of the fitted classifier: what its file holds, and what a file
        that embeds it (an enrolment profile) stores."""
        self._check()
        meta = {"classes": list(self.classes_), "fps": self.fps, "sr": self.sr,
                "active_db": self.active_db, "shrinkage": self.shrinkage,
                "features": front_end_record(self.features), "n_train": self.n_train_,
                "clip_features": CLIP_FEATURES_VERSION, "temperature": self.temperature_,
                "reject_below": self.reject_below_, "max_false_reject": self.max_false_reject}
        return {k: getattr(self, f"{k}_") for k in _ARRAYS}, meta

    @classmethod
    def from_arrays(cls, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray],
                    path: str | Path | None = None) -> ActionClassifier:
        """The inverse of ``to_arrays``; a malformed record is a ModelFileError naming ``path``."""
        missing = sorted(set(_ARRAYS) - set(arrays))
        if missing:
            raise ModelFileError(f"missing classifier arrays {missing}", path=path, field="arrays")
        features = check_front_end(meta.get("features"), path)  # another front end: refused
        if meta.get("clip_features") != CLIP_FEATURES_VERSION:
            raise ModelFileError(f"classifier of clip features {meta.get('clip_features', 1)}, this nsa computes "
                                 f"{CLIP_FEATURES_VERSION}: retrain it with `nsa detect train` (or re-enroll)",
                                 path=path, field="clip_features")
        try:
            clf = cls(fps=meta["fps"], sr=meta["sr"], active_db=meta["active_db"],
                      shrinkage=meta["shrinkage"], features=features)
            clf.classes_ = tuple(meta["classes"])
            clf.n_train_ = int(meta["n_train"])
            clf.temperature_ = float(meta["temperature"])
            clf.reject_below_ = float(meta["reject_below"])
            clf.max_false_reject = float(meta["max_false_reject"])
            if not (clf.temperature_ > 0 and np.isfinite(clf.temperature_) and 0 <= clf.reject_below_ <= 1):
                raise ValueError(f"temperature {clf.temperature_} / reject_below {clf.reject_below_} out of range")
        except (KeyError, TypeError, ValueError, OverflowError, InputError) as e:
            raise ModelFileError(f"malformed classifier record: {e}", path=path, field="classes") from e
        clf.mean_, clf.scale_, clf.coef_, clf.intercept_ = (np.asarray(arrays[k]) for k in _ARRAYS)
        d = clf.mean_.shape[0] if clf.mean_.ndim == 1 else -1
        shapes = {"mean": (clf.mean_, (d,)), "scale": (clf.scale_, (d,)),
                  "coef": (clf.coef_, (len(clf.classes_), d)), "intercept": (clf.intercept_, (len(clf.classes_),))}
        for name, (a, shape) in shapes.items():  # found by the content fuzz: 0-d and text arrays
            if a.shape != shape or a.dtype.kind not in "fiu" or not np.isfinite(a).all():
                raise ModelFileError(f"{name} shape {a.shape} ({a.dtype}) does not fit {len(clf.classes_)} "
                                     f"classes x {d} features: expected finite numbers of shape {shape}",
                                     path=path, field=name)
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
    clips = []
    for sub in sorted(p for p in folder.iterdir() if p.is_dir()):
        for p in sorted(sub.iterdir()):
            if p.suffix.lower() in AUDIO_EXTS:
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
        raise InputError(f"clip too short: {audio.duration:.3f} s", path=path)
    return A


def scan_other_folder(folder: str | Path) -> list[Path]:
    """The audio clips (any depth) of a user's folder of non-target sounds (``--other DIR``)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a folder of 'other' clips (expected DIR/*.wav of sounds that are none of "
                         f"{', '.join(ACTIONS)})", path=folder)
    paths = sorted(p for p in folder.rglob("*") if p.suffix.lower() in AUDIO_EXTS and p.is_file())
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


def train_from_folder(folder: str | Path, sr: int = 48000, fps: float = 60.0,
                      other_dirs: Sequence[str | Path] = (), n_generated: int = 0,
                      seed: int = 0) -> tuple[ActionClassifier, list[Clip]]:
    """A classifier fitted on every clip of a folder-per-label set plus the clips of each of
    ``other_dirs`` and ``n_generated`` generated sounds per family as ``other``; and the clips
    (the labelled folder's, then the other folders')."""
    clips = scan_folder(folder)
    for d in other_dirs:
        clips += [Clip(p, "other", "other", f"other:{Path(d).name}:{p.stem}") for p in scan_other_folder(d)]
    clf = ActionClassifier(fps=fps, sr=sr)
    X = [clip_mfcc(c.path, sr, fps, clf.features) for c in clips]
    y = [c.label for c in clips]
    groups = [c.speaker for c in clips]
    for i, (fam, A) in enumerate(generated_other(n_generated, seed, sr, fps, clf.features)):
        X.append(A)
        y.append("other")
        groups.append(f"generated:{fam}:{i}")
    return clf.fit(X, y, groups), clips
