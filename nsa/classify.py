"""The audio-only action classifier: laugh / cry / sneeze / yawn / other from one clip's MFCCs.

Clip-level statistics of the MFCCs (mean, spread and mean |delta| of every coefficient over the
active frames, the energy envelope's shape and its modulation spectrum: a laugh pulses at 4-6 Hz,
a yawn does not). Shrinkage LDA (scikit-learn) fits it; the fitted model is a standardisation
plus a linear softmax, stored as plain arrays, so loading needs neither pickle nor sklearn.
Training data is a folder of clips, one sub-folder per label (``scan_folder``).
"""

from __future__ import annotations

import csv
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nsa.errors import InputError, ModelFileError
from nsa.features import MfccConfig, check_front_end, front_end_record, mfcc
from nsa.hmm.takes import features_config
from nsa.io.audio import load_audio
from nsa.io.arrayfile import load_arrays, read_kind, save_arrays
from nsa.markers import ACTIONS

CLASSES: tuple[str, ...] = (*ACTIONS, "other")
FORMAT = "nsa-action-classifier"
FORMAT_VERSION = 2        # 1 was an .npz + .json pair
_ARRAYS = ("mean", "scale", "coef", "intercept")
AUDIO_EXTS = (".wav", ".flac", ".ogg")
_DB = 10.0 / np.log(10.0)        # natural-log energy -> dB
_MOD_BANDS = ((0.5, 2.0), (2.0, 4.0), (4.0, 6.0), (6.0, 10.0), (10.0, 20.0))  # Hz


# --- clip features ------------------------------------------------------------------------------
def clip_features(A: np.ndarray, fps: float = 60.0, active_db: float = 30.0) -> np.ndarray:
    """One vector per clip from its MFCCs ``(T, D)`` (column 0 = log energy).

    Statistics are over the active frames (within ``active_db`` of the loudest), so leading and
    trailing silence do not dilute them; the modulation spectrum is of the whole envelope.
    """
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] < 3:
        raise InputError(f"expected MFCCs (T >= 3, D), got shape {A.shape}", field="features")
    e_db = A[:, 0] * _DB
    act = e_db > e_db.max() - active_db
    Aa = A[act]
    d = np.abs(np.diff(A, axis=0))
    da = d[act[1:]] if act[1:].any() else d
    env = e_db - e_db.mean()
    n_fft = max(256, 1 << int(np.ceil(np.log2(len(env)))))
    spec = np.abs(np.fft.rfft(env * np.hanning(len(env)), n=n_fft))
    f = np.fft.rfftfreq(n_fft, 1.0 / fps)
    bands = np.log(np.array([spec[(f >= lo) & (f < hi)].mean() + 1e-9 for lo, hi in _MOD_BANDS]))
    shape = [act.sum() / fps, act.mean(), np.percentile(e_db, 90) - np.percentile(e_db, 10)]
    return np.concatenate([Aa.mean(0), Aa.std(0), da.mean(0), shape, bands - bands.mean()])


# --- the classifier ------------------------------------------------------------------------------
def log_softmax(z: np.ndarray) -> np.ndarray:
    """Normalised log-probabilities along the last axis."""
    z = z - z.max(axis=-1, keepdims=True)
    return z - np.log(np.exp(z).sum(axis=-1, keepdims=True))


class ActionClassifier:
    """Standardised clip features -> shrinkage LDA -> linear softmax over ``classes_``."""

    def __init__(self, fps: float = 60.0, sr: int = 48000, active_db: float = 30.0,
                 shrinkage: float | str = "auto", features: MfccConfig | None = None):
        self.fps = float(fps)
        self.sr = int(sr)
        self.active_db = float(active_db)
        self.shrinkage = shrinkage
        self.features = features or default_features()

    def _check(self) -> None:
        if not hasattr(self, "coef_"):
            raise InputError("classifier is not fitted: call fit() or load()", field="classifier")

    def fit(self, X: Sequence[np.ndarray], y: Sequence[str]) -> ActionClassifier:
        """``X``: MFCCs ``(T, D)`` of each clip; ``y``: its label (one of ``CLASSES``)."""
        from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

        if len(X) != len(y):
            raise InputError(f"{len(X)} clips but {len(y)} labels", field="labels")
        bad = sorted({lab for lab in y if lab not in CLASSES})
        if bad:
            raise InputError(f"unknown labels {bad}; expected some of {CLASSES}", field="labels")
        present = [c for c in CLASSES if c in set(y)]
        if len(present) < 2:
            raise InputError(f"need at least two classes to train, got {present}", field="labels")
        F = np.stack([clip_features(a, self.fps, self.active_db) for a in X])
        self.mean_ = F.mean(0)
        self.scale_ = F.std(0)
        self.scale_[self.scale_ < 1e-9] = 1.0
        Z = (F - self.mean_) / self.scale_
        lda = LinearDiscriminantAnalysis(solver="lsqr", shrinkage=self.shrinkage).fit(Z, list(y))
        self.classes_ = tuple(str(c) for c in lda.classes_)
        coef = np.atleast_2d(lda.coef_)
        intercept = np.atleast_1d(lda.intercept_)
        if len(self.classes_) == 2:  # sklearn returns one row for two classes
            coef = np.vstack([-coef, coef]) / 2.0
            intercept = np.array([-intercept[0], intercept[0]]) / 2.0
        self.coef_ = coef
        self.intercept_ = intercept
        self.n_train_ = len(y)
        return self

    def log_proba(self, A: np.ndarray) -> np.ndarray:
        """Log-posterior over ``classes_`` for one clip's MFCCs ``(T, D)``."""
        self._check()
        z = (clip_features(A, self.fps, self.active_db) - self.mean_) / self.scale_
        return log_softmax(self.coef_ @ z + self.intercept_)

    def predict(self, A: np.ndarray) -> tuple[str, float]:
        """The most probable label and its probability."""
        lp = self.log_proba(A)
        i = int(np.argmax(lp))
        return self.classes_[i], float(np.exp(lp[i]))

    # -- files ------------------------------------------------------------------------------------
    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """(arrays, metadata) of the fitted classifier: what its file holds, and what a file
        that embeds it (an enrolment profile) stores."""
        self._check()
        meta = {"classes": list(self.classes_), "fps": self.fps, "sr": self.sr,
                "active_db": self.active_db, "shrinkage": self.shrinkage,
                "features": front_end_record(self.features), "n_train": self.n_train_}
        return {k: getattr(self, f"{k}_") for k in _ARRAYS}, meta

    @classmethod
    def from_arrays(cls, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray],
                    path: str | Path | None = None) -> ActionClassifier:
        """The inverse of ``to_arrays``; a malformed record is a ModelFileError naming ``path``."""
        missing = sorted(set(_ARRAYS) - set(arrays))
        if missing:
            raise ModelFileError(f"missing classifier arrays {missing}", path=path, field="arrays")
        features = check_front_end(meta.get("features"), path)  # another front end: refused
        try:
            clf = cls(fps=meta["fps"], sr=meta["sr"], active_db=meta["active_db"],
                      shrinkage=meta["shrinkage"], features=features)
            clf.classes_ = tuple(meta["classes"])
            clf.n_train_ = int(meta["n_train"])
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


def train_from_folder(folder: str | Path, sr: int = 48000,
                      fps: float = 60.0) -> tuple[ActionClassifier, list[Clip]]:
    """A classifier fitted on every clip of a folder-per-label set, and the clips."""
    clips = scan_folder(folder)
    clf = ActionClassifier(fps=fps, sr=sr)
    X = [clip_mfcc(c.path, sr, fps, clf.features) for c in clips]
    return clf.fit(X, [c.label for c in clips]), clips
