"""Event detection in a continuous stream, and action classification from audio alone.

The paper says a non-speech sound "must first be detected" and stops there. Two pieces:

* ``EventDetector``: per-frame log energy against a tracked noise floor, with hysteresis (a
  higher threshold to start an event than to keep it) and a hangover (an event ends only after
  ``hangover_s`` below the lower threshold), so the bursts of one laugh make one event.
* ``ActionClassifier``: laugh / cry / sneeze / yawn / other from clip-level statistics of the
  MFCCs (mean, spread and mean |delta| of every coefficient over the active frames, the energy
  envelope's shape and its modulation spectrum: a laugh pulses at 4-6 Hz, a yawn does not).
  Shrinkage LDA (scikit-learn) fits it; the fitted model is a standardisation plus a linear
  softmax, stored as plain arrays (npz) + JSON, so loading needs neither pickle nor sklearn.

Combining with an HMM bank (``fuse``): the bank scores the event's MFCCs under every action's
models; per action the best log-likelihood, divided by the number of frames and by a
temperature, is a log-softmax over actions. The fused log-posterior of each action is
``log p_clf(action) + weight * log p_bank(action)``; "other" has no bank model, so it gets the
bank's mean log-probability (the bank neither argues for nor against it), then all are
renormalised. ``weight=0`` is the classifier alone.
"""

from __future__ import annotations

import csv
import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nsa.errors import InputError, ModelFileError
from nsa.features import MfccConfig, mfcc
from nsa.io.atomic import atomic_path, write_text
from nsa.io.jsonable import read_record
from nsa.markers import ACTIONS

CLASSES: tuple[str, ...] = (*ACTIONS, "other")
FORMAT = "nsa-action-classifier"
FORMAT_VERSION = 1
AUDIO_EXTS = (".wav", ".flac", ".ogg")
_DB = 10.0 / np.log(10.0)        # natural-log energy -> dB
_MOD_BANDS = ((0.5, 2.0), (2.0, 4.0), (4.0, 6.0), (6.0, 10.0), (10.0, 20.0))  # Hz


# --- event detection ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Event:
    onset: int           # first frame of the event
    offset: int          # first frame after it


class EventDetector:
    """Streaming onset/offset detection on per-frame log energy (MFCC column 0, natural log).

    ``push(e)`` returns ``"onset"`` or ``"offset"`` on the frame the decision is made, else None;
    ``onset_frame``/``offset_frame`` then give the frame the event really started/ended (the
    decision comes ``attack`` frames after the onset and ``hangover`` frames after the offset).
    The noise floor is a low percentile of the last ``floor_window_s`` of quiet frames (minimum
    statistics: a lone digital-silence frame cannot drag it down, a burst cannot lift it); it
    is frozen during an event. An event longer than ``max_event_s`` is a change of background,
    not an event: it is closed and the floor restarts from the current level.
    """

    def __init__(self, fps: float = 60.0, on_db: float = 8.0, off_db: float = 4.0,
                 attack_s: float = 0.03, hangover_s: float = 1.0, min_event_s: float = 0.12,
                 max_event_s: float = 12.0, floor_window_s: float = 2.0, floor_percentile: float = 20.0):
        if not on_db > off_db >= 0:
            raise InputError(f"expected on_db > off_db >= 0, got on_db={on_db}, off_db={off_db}",
                             field="detect")
        self.fps = float(fps)
        self.on_db, self.off_db = float(on_db), float(off_db)
        self.attack = max(1, int(round(attack_s * fps)))
        self.hangover = max(1, int(round(hangover_s * fps)))
        self.min_event = max(1, int(round(min_event_s * fps)))
        self.max_event = int(round(max_event_s * fps))
        self.floor_percentile = float(floor_percentile)
        self._hist = np.zeros(max(8, int(round(floor_window_s * fps))))
        self.reset()

    def reset(self) -> None:
        self.t = 0
        self._n_hist = 0
        self.floor_db: float | None = None
        self.active = False
        self._run = 0
        self._quiet = 0
        self.onset_frame = -1
        self.offset_frame = -1

    def _note_quiet(self, e: float) -> None:
        h = self._hist
        h[self._n_hist % len(h)] = e
        self._n_hist += 1
        k = min(self._n_hist, len(h))
        self.floor_db = float(np.percentile(h[:k], self.floor_percentile))

    def push(self, log_energy: float) -> str | None:
        e = float(log_energy) * _DB
        t = self.t
        self.t += 1
        if self.floor_db is None:
            self._note_quiet(e)
        assert self.floor_db is not None
        if not self.active:
            if e > self.floor_db + self.on_db:
                self._run += 1
                if self._run >= self.attack:
                    self.active, self._quiet = True, 0
                    self.onset_frame = t - self._run + 1
                    return "onset"
                return None
            self._run = 0
            self._note_quiet(e)
            return None
        self._quiet = self._quiet + 1 if e < self.floor_db + self.off_db else 0
        if t + 1 - self.onset_frame >= self.max_event:
            self.active, self._run = False, 0
            self.offset_frame = t + 1
            self._n_hist = 0
            self._note_quiet(e)
            return "offset"
        if self._quiet >= self.hangover:
            self.active, self._run = False, 0
            self.offset_frame = t + 1 - self._quiet
            return "offset"
        return None


def detect_events(log_energy: np.ndarray, detector: EventDetector | None = None) -> list[Event]:
    """Batch form: every event in a clip (events shorter than ``min_event_s`` are dropped)."""
    det = detector or EventDetector()
    det.reset()
    events = []
    for e in np.asarray(log_energy, dtype=float):
        if det.push(e) == "offset" and det.offset_frame - det.onset_frame >= det.min_event:
            events.append(Event(det.onset_frame, det.offset_frame))
    if det.active and det.t - det.onset_frame >= det.min_event:
        events.append(Event(det.onset_frame, det.t))
    return events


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
def _log_softmax(z: np.ndarray) -> np.ndarray:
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
        return _log_softmax(self.coef_ @ z + self.intercept_)

    def predict(self, A: np.ndarray) -> tuple[str, float]:
        """The most probable label and its probability."""
        lp = self.log_proba(A)
        i = int(np.argmax(lp))
        return self.classes_[i], float(np.exp(lp[i]))

    # -- files ------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """``path`` (.npz, the arrays) and ``path`` with .json (metadata), both atomic."""
        self._check()
        path = Path(path).with_suffix(".npz")
        with atomic_path(path, suffix=".npz") as tmp:
            np.savez(tmp, mean=self.mean_, scale=self.scale_, coef=self.coef_,
                     intercept=self.intercept_)
        meta = {"format": FORMAT, "format_version": FORMAT_VERSION, "classes": list(self.classes_),
                "fps": self.fps, "sr": self.sr, "active_db": self.active_db,
                "shrinkage": self.shrinkage, "features": asdict(self.features),
                "n_train": self.n_train_,
                "npz_sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
        write_text(path.with_suffix(".json"), json.dumps(meta, indent=2, sort_keys=True))
        return path

    @classmethod
    def load(cls, path: str | Path) -> ActionClassifier:
        path = Path(path).with_suffix(".npz")
        meta_path = path.with_suffix(".json")
        for p in (path, meta_path):
            if not p.is_file():
                raise ModelFileError("classifier file missing (train one with `nsa detect train`)",
                                     path=p)
        meta = read_record(meta_path, FORMAT, FORMAT_VERSION)
        if hashlib.sha256(path.read_bytes()).hexdigest() != meta.get("npz_sha256"):
            raise ModelFileError("arrays do not match the hash in the JSON (modified or replaced?)",
                                 path=path, field="npz_sha256")
        clf = cls(fps=meta["fps"], sr=meta["sr"], active_db=meta["active_db"],
                  shrinkage=meta["shrinkage"], features=MfccConfig.from_mapping(meta["features"]))
        with np.load(path, allow_pickle=False) as z:
            clf.mean_, clf.scale_ = z["mean"], z["scale"]
            clf.coef_, clf.intercept_ = z["coef"], z["intercept"]
        clf.classes_ = tuple(meta["classes"])
        clf.n_train_ = int(meta["n_train"])
        if clf.coef_.shape != (len(clf.classes_), clf.mean_.shape[0]):
            raise ModelFileError(f"coef shape {clf.coef_.shape} does not fit {len(clf.classes_)} "
                                 f"classes x {clf.mean_.shape[0]} features", path=path, field="coef")
        return clf


def default_features() -> MfccConfig:
    """The bank's feature settings (config/model.toml), so one MFCC stream serves both."""
    from nsa.hmm.takes import features_config

    return features_config()


# --- fusion with a bank ----------------------------------------------------------------------------
def fuse(classes: Sequence[str], clf_log_proba: np.ndarray, bank_action_loglik: Mapping[str, float],
         n_frames: int, weight: float = 1.0, temperature: float = 1.0) -> np.ndarray:
    """Fused log-posterior over ``classes`` (see the module docstring)."""
    lp = np.asarray(clf_log_proba, dtype=float).copy()
    if weight == 0 or not bank_action_loglik:
        return lp
    acts = [c for c in classes if c in bank_action_loglik]
    z = np.array([bank_action_loglik[a] for a in acts]) / (max(n_frames, 1) * temperature)
    bank_lp = dict(zip(acts, _log_softmax(z)))
    mean_lp = float(np.mean(list(bank_lp.values())))
    for i, c in enumerate(classes):
        lp[i] += weight * bank_lp.get(c, mean_lp)
    return _log_softmax(lp)


def bank_action_loglik(bank: Any, A: np.ndarray) -> dict[str, float]:
    """Per action, the best log-likelihood of ``A`` among the bank's models of that action."""
    out: dict[str, float] = {}
    for name, s in bank.score(A).items():
        act = bank.entries[name].action
        if act is not None:
            out[act] = max(out.get(act, -np.inf), float(s))
    return out


@dataclass(frozen=True)
class Choice:
    """What to animate an event with: the action, the bank model (None: no model of it), the
    action's fused probability, and the probability of every action."""
    action: str
    model: str | None
    confidence: float
    probs: dict[str, float]

    def to_dict(self) -> dict[str, Any]:
        return {"action": self.action, "model": self.model, "confidence": self.confidence,
                "probs": self.probs}


def choose_model(bank: Any, A: np.ndarray, classifier: ActionClassifier | None = None,
                 weight: float = 1.0, temperature: float = 1.0) -> Choice:
    """Classify an event's MFCCs ``A`` and pick the best-scoring bank model of that action.

    With a classifier, its posterior is fused with the bank's (``fuse``); without, the bank's
    per-action likelihoods alone decide. A bank without action labels (per-person) gives the
    best model overall, and the classifier's action.
    """
    scores = {n: float(s) for n, s in bank.score(A).items()}
    per_action: dict[str, float] = {}
    for name, s in scores.items():
        act = bank.entries[name].action
        if act is not None:
            per_action[act] = max(per_action.get(act, -np.inf), s)
    if classifier is not None:
        classes = list(classifier.classes_)
        lp = fuse(classes, classifier.log_proba(A), per_action, len(A), weight, temperature)
    elif per_action:
        classes = list(per_action)
        lp = _log_softmax(np.array([per_action[c] for c in classes]) / (max(len(A), 1) * temperature))
    else:
        best = max(scores, key=scores.get)
        return Choice("unknown", best, 1.0, {})
    probs = {c: float(np.exp(v)) for c, v in zip(classes, lp)}
    action = max(probs, key=probs.get)
    if per_action:
        models = [n for n in scores if bank.entries[n].action == action]
    else:
        models = list(scores)
    model = max(models, key=scores.get) if models else None
    return Choice(action, model, probs[action], probs)


# --- labelled folders and cross-validation -----------------------------------------------------------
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
    from nsa.io.audio import load_audio

    audio = load_audio(path, sr=sr)
    A = mfcc(audio.samples, audio.sr, fps, config=features or default_features())
    if A.shape[0] < 3:
        raise InputError(f"clip too short: {audio.duration:.3f} s", path=path)
    return A


def train_from_folder(folder: str | Path, sr: int = 48000, fps: float = 60.0) -> tuple[ActionClassifier, list[Clip]]:
    clips = scan_folder(folder)
    clf = ActionClassifier(fps=fps, sr=sr)
    X = [clip_mfcc(c.path, sr, fps, clf.features) for c in clips]
    return clf.fit(X, [c.label for c in clips]), clips


def _scores(y: np.ndarray, pred: np.ndarray, labels: list[str]) -> dict[str, Any]:
    conf = np.array([[int(np.sum((y == a) & (pred == b))) for b in labels] for a in labels])
    per_class = {a: float(conf[i, i] / conf[i].sum()) for i, a in enumerate(labels)}
    return {"accuracy": float(np.mean(pred == y)),
            "balanced_accuracy": float(np.mean(list(per_class.values()))),
            "per_class": per_class, "confusion": conf.tolist()}


def cross_validate(folder: str | Path, n_folds: int = 5, seed: int = 0, sr: int = 48000,
                   fps: float = 60.0, bank: Any = None,
                   weights: Sequence[float] = (0.03, 0.1, 0.3, 1.0)) -> dict[str, Any]:
    """Speaker-disjoint stratified k-fold accuracy: no speaker is in both train and test.

    With a ``bank``, also the bank alone (its per-action likelihoods; "other" cannot win) and
    the classifier fused with it at each of ``weights`` (``fuse``), on the same folds.
    """
    from sklearn.model_selection import StratifiedGroupKFold

    clips = scan_folder(folder)
    feats = default_features()
    X = [clip_mfcc(c.path, sr, fps, feats) for c in clips]
    y = np.array([c.label for c in clips])
    groups = np.array([c.speaker for c in clips])
    labels = [c for c in CLASSES if c in set(y)]
    log_p = np.zeros((len(y), len(labels)))
    cv = StratifiedGroupKFold(n_splits=n_folds, shuffle=True, random_state=seed)
    for train, test in cv.split(np.zeros(len(y)), y, groups):
        assert not set(groups[train]) & set(groups[test])
        clf = ActionClassifier(fps=fps, sr=sr, features=feats).fit([X[i] for i in train], list(y[train]))
        order = [clf.classes_.index(c) for c in labels]
        for i in test:
            log_p[i] = clf.log_proba(X[i])[order]
    pred = np.array(labels, dtype=object)[np.argmax(log_p, axis=1)]
    out = {"n_clips": len(y), "n_speakers": len(set(groups)), "folds": n_folds, "seed": seed,
           "majority_baseline": float(max(np.mean(y == a) for a in labels)), "labels": labels,
           **_scores(y, pred, labels)}
    if bank is not None:
        ll = [bank_action_loglik(bank, a) for a in X]
        acts = [a for a in labels if a in ll[0]]
        bank_pred = np.array([max(acts, key=d.get) for d in ll], dtype=object)
        out["bank_alone"] = _scores(y, bank_pred, labels)
        out["fused"] = {}
        for w in weights:
            fp = [labels[int(np.argmax(fuse(labels, log_p[i], ll[i], len(X[i]), w)))] for i in range(len(y))]
            out["fused"][f"{w:g}"] = _scores(y, np.array(fp, dtype=object), labels)
    return out


def cv_markdown(result: dict[str, Any], command: str) -> str:
    labels = result["labels"]
    lines = ["# Action classifier: speaker-disjoint cross-validation", "",
             f"Command: `{command}`", "",
             f"{result['n_clips']} clips, {result['n_speakers']} speakers, {result['folds']} folds "
             f"(StratifiedGroupKFold by speaker, seed {result['seed']}).", "",
             f"- accuracy: {result['accuracy']:.3f}",
             f"- balanced accuracy (mean per-class recall): {result['balanced_accuracy']:.3f}",
             f"- majority-class baseline: {result['majority_baseline']:.3f}", "",
             "| class | recall |", "| --- | --- |"]
    lines += [f"| {a} | {result['per_class'][a]:.3f} |" for a in labels]
    if "bank_alone" in result:
        lines += ["", "With the HMM bank (`nsa.detect.fuse`; weight 0 is the classifier alone):", "",
                  "| method | accuracy | balanced | " + " | ".join(labels) + " |",
                  "| --- | --- | --- |" + " --- |" * len(labels)]
        rows = [("classifier alone", result), ("bank alone", result["bank_alone"])]
        rows += [(f"fused, weight {w}", r) for w, r in result["fused"].items()]
        for name, r in rows:
            lines.append(f"| {name} | {r['accuracy']:.3f} | {r['balanced_accuracy']:.3f} | "
                         + " | ".join(f"{r['per_class'][a]:.2f}" for a in labels) + " |")
        best_w, best = max(result["fused"].items(), key=lambda kv: kv[1]["accuracy"])
        verdict = "helps" if best["accuracy"] > result["accuracy"] else "does not help"
        lines += ["", f"Fusing the bank's likelihoods {verdict} on these clips (best fused accuracy "
                  f"{best['accuracy']:.3f} at weight {best_w}, classifier alone {result['accuracy']:.3f}); "
                  "`select.bank_weight` in config/live.toml follows this table."]
    lines += ["", "Confusion matrix (rows: true, columns: predicted):", "",
              "| true \\ pred | " + " | ".join(labels) + " |",
              "| --- |" + " --- |" * len(labels)]
    for a, row in zip(labels, result["confusion"]):
        lines.append(f"| {a} | " + " | ".join(str(v) for v in row) + " |")
    return "\n".join(lines) + "\n"
