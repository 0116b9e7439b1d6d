"""A speaker profile: what ``nsa enroll`` learns from a minute or two of one user's voice.

One ``nsa.io.arrayfile`` of kind ``nsa-profile``: the action classifier trained on the user's
takes (its arrays under ``clf.``), a reference to the bank it goes with (the bank adapted to the
voice, written beside the profile as ``<profile>.bank.npz``: its path and the file's SHA-256),
the fingerprint of the bank it was made *from*, the event detector's thresholds for the room,
the audio front end it was made with, the speaker's name, the date, and the enrolment report
(per-action cross-validated accuracy, what to re-record).

A profile is refused, with a one-line error that says to re-enroll, when it was made with
another audio front end, when its bank file changed or is missing, or when the command is asked
to run with a bank that is neither the one the profile was made from nor its adapted copy.
The active profile (``nsa enroll --activate``) is named in ``active_profile.json`` in the user
config folder (``nsa.paths.user_config_dir``).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import logging
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nsa.classify import CLASSES, ActionClassifier
from nsa.errors import InputError, ModelFileError
from nsa.features import MfccConfig, check_front_end, front_end_record
from nsa.io.arrayfile import array_sha256, load_arrays, save_arrays
from nsa.io.atomic import write_text
from nsa.markers import ACTIONS
from nsa.paths import user_config_dir

log = logging.getLogger(__name__)

FORMAT = "nsa-profile"
FORMAT_VERSION = 1
ACTIVE_FILE = "active_profile.json"
REENROLL = "re-enroll with `nsa enroll` (or run with --no-profile)"
# An action whose takes the speaker's own cross-validation gets right less often than this is
# reported as weak, with what to re-record.
WEAK_ACCURACY = 0.6     # with 3 takes: one of three recognised is weak, two is not
_DB = 10.0 / np.log(10.0)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def bank_fingerprint(bank: Any) -> str:
    """SHA-256 of a bank's content (every model's arrays, the preprocessor, the front end), so
    the same bank is recognised whatever file or cache folder it was loaded from."""
    from nsa.hmm.modelfile import model_arrays

    h = hashlib.sha256(json.dumps(front_end_record(bank.features), sort_keys=True).encode())
    for name in sorted(bank.names):
        h.update(name.encode())
        for k, v in sorted(model_arrays(bank.model(name)).items()):
            h.update(k.encode() + array_sha256(v).encode())
    if bank.preprocessor is not None:
        for k, v in sorted(bank.preprocessor.to_arrays().items()):
            h.update(k.encode() + array_sha256(np.asarray(v)).encode())
    return h.hexdigest()


@dataclass
class Profile:
    """What a profile file holds (see the module docstring)."""
    name: str
    classifier: ActionClassifier
    features: dict[str, Any]                  # front_end_record of the bank's front end
    bank_file: str                            # the adapted bank, relative to the profile's folder
    bank_sha256: str = ""
    bank_fingerprint: str = ""                # of the adapted bank (content, not file bytes)
    base_bank_fingerprint: str = ""           # of the bank it was made from
    adapted: bool = False                     # False: the bank is a copy of the base bank
    detect: dict[str, float] = field(default_factory=dict)   # EventDetector overrides
    room: dict[str, Any] = field(default_factory=dict)        # measured levels (dBFS)
    report: dict[str, Any] = field(default_factory=dict)      # cross-validation, advice
    created: str = ""
    path: Path | None = None

    # -- file ---------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Atomic; the bank file must already be written beside it (its hash is recorded)."""
        path = Path(path).with_suffix(".npz")
        bank = path.parent / self.bank_file
        if not bank.is_file():
            raise InputError("the profile's bank file is missing: write it first", path=bank)
        self.bank_sha256 = file_sha256(bank)
        self.created = self.created or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
        arrays, clf_meta = self.classifier.to_arrays()
        meta = {"name": self.name, "created": self.created, "classifier": clf_meta,
                "features": self.features,
                "bank": {"file": self.bank_file, "sha256": self.bank_sha256,
                         "fingerprint": self.bank_fingerprint,
                         "base_fingerprint": self.base_bank_fingerprint, "adapted": self.adapted},
                "detect": self.detect, "room": self.room, "report": self.report}
        save_arrays(path, FORMAT, FORMAT_VERSION, {f"clf.{k}": v for k, v in arrays.items()}, meta)
        self.path = path
        return path

    @classmethod
    def load(cls, path: str | Path) -> Profile:
        """A profile file; another front end, a malformed record or a damaged file is refused."""
        path = Path(path)
        try:
            record, arrays = load_arrays(path, FORMAT, FORMAT_VERSION, what="profile")
        except ModelFileError as e:
            raise ModelFileError(f"{e}; {REENROLL}") from e
        feats = record.get("features")
        if not isinstance(feats, dict):
            raise ModelFileError(f"no front-end record: {REENROLL}", path=path, field="features")
        check_front_end(feats, path, REENROLL)  # another front end (a newer nsa's: upgrade): re-enroll
        detect = record.get("detect") or {}
        if not isinstance(detect, dict) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in detect.values()):
            raise ModelFileError(f"malformed detector settings {detect!r} (expected numbers by name); {REENROLL}",
                                 path=path, field="detect")
        try:
            bank = record["bank"]
            clf = ActionClassifier.from_arrays(
                record["classifier"], {k[4:]: v for k, v in arrays.items() if k.startswith("clf.")}, path)
            return cls(name=str(record["name"]), classifier=clf, features=dict(feats),
                       bank_file=str(bank["file"]), bank_sha256=str(bank["sha256"]),
                       bank_fingerprint=str(bank["fingerprint"]),
                       base_bank_fingerprint=str(bank["base_fingerprint"]),
                       adapted=bool(bank["adapted"]), detect=dict(record.get("detect") or {}),
                       room=dict(record.get("room") or {}), report=dict(record.get("report") or {}),
                       created=str(record.get("created", "")), path=path)
        except (KeyError, TypeError, AttributeError) as e:
            raise ModelFileError(f"malformed profile record ({e}); {REENROLL}", path=path,
                                 field="bank") from e
        except ModelFileError as e:
            raise ModelFileError(f"{e}; {REENROLL}") from e

    @property
    def front_end(self) -> MfccConfig:
        return MfccConfig.from_mapping({k: v for k, v in self.features.items() if k != "front_end"})

    @property
    def bank_path(self) -> Path:
        base = self.path.parent if self.path is not None else Path(".")
        return base / self.bank_file

    def describe(self) -> str:
        """The one line a command prints about the profile it uses."""
        what = "adapted bank" if self.adapted else "bank (not adapted)"
        return f"profile {self.name!r} ({self.path}, {self.created[:10]}; {what} {self.bank_file})"

    # -- the bank it goes with ---------------------------------------------------------------------
    def load_bank(self) -> Any:
        """The profile's bank file, refused when it is missing or changed since enrolment."""
        from nsa.hmm.bank import Bank

        path = self.bank_path
        if not path.is_file():
            raise ModelFileError(f"profile {self.name!r}: its bank file is missing; {REENROLL}", path=path)
        if file_sha256(path) != self.bank_sha256:
            raise ModelFileError(f"profile {self.name!r}: its bank file changed since enrolment; "
                                 f"{REENROLL}", path=path, field="sha256")
        bank = Bank.load(path)
        self.check_front_end(bank)
        return bank

    def check_front_end(self, bank: Any) -> None:
        if front_end_record(bank.features) != self.features:
            raise ModelFileError(f"profile {self.name!r} was made with another audio front end than "
                                 f"the bank's; {REENROLL}", path=self.path, field="features")

    def check_bank(self, bank: Any, what: str = "the bank") -> None:
        """``bank`` (e.g. ``--model``) must be the one the profile was made from or its adapted copy."""
        self.check_front_end(bank)
        fp = bank_fingerprint(bank)
        if fp not in (self.base_bank_fingerprint, self.bank_fingerprint):
            raise ModelFileError(f"profile {self.name!r} was made for another bank than {what}; "
                                 f"{REENROLL} --model ...", path=self.path, field="bank")

    def detector_settings(self, base: Mapping[str, float]) -> dict[str, float]:
        """``[detect]`` of config/live.toml with the room's thresholds on top."""
        return {**dict(base), **self.detect}


# -- the active profile --------------------------------------------------------------------------
def active_file() -> Path:
    return user_config_dir() / ACTIVE_FILE


def activate(path: str | Path) -> Path:
    """Record ``path`` (made absolute) as the active profile; returns the record's path."""
    profile = Path(path).resolve()
    Profile.load(profile)  # only a readable profile becomes active
    out = active_file()
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text(out, json.dumps({"profile": str(profile)}, indent=2) + "\n")
    return out


def active_profile() -> Profile | None:
    """The active profile, None when none is set; a set but unusable one is an error (the user
    asked for it: silently running without it would hide that)."""
    rec = active_file()
    if not rec.is_file():
        return None
    try:
        path = json.loads(rec.read_text())["profile"]
    except (ValueError, KeyError, TypeError) as e:
        raise InputError(f"unreadable active-profile record ({e}); run `nsa enroll --activate` "
                         "again or delete it", path=rec) from e
    return Profile.load(path)


# -- training: takes -> classifier, cross-validation, room thresholds ------------------------------
@dataclass(frozen=True)
class Take:
    """One enrolment take: its label, the event's MFCCs (bank front end), and where it came from."""
    label: str             # one of CLASSES ("other" for room noise and speech)
    A: np.ndarray          # (T, D) features of the detected event
    source: str = ""       # file name or "take 2 of laugh"
    kind: str = ""         # the prompt/folder it came from ("room", "speech", "cough", ...)


def cross_validate_takes(takes: Sequence[Take], fps: float, sr: int,
                         features: MfccConfig) -> dict[str, Any]:
    """Leave-one-take-out accuracy of the classifier on the speaker's own takes, per action, with
    what each misclassified take was taken for."""
    labels = [t.label for t in takes]
    pred: list[str | None] = []
    for i in range(len(takes)):
        rest = [j for j in range(len(takes)) if j != i]
        n_classes = len({labels[j] for j in rest})
        if n_classes < 2 or len(rest) <= n_classes:  # LDA needs more takes than classes
            pred.append(None)
            continue
        with warnings.catch_warnings():  # a class left with one take: sklearn says so per fold
            warnings.filterwarnings("ignore", "Only one sample available", UserWarning)
            clf = ActionClassifier(fps=fps, sr=sr, features=features).fit(
                [takes[j].A for j in rest], [labels[j] for j in rest])
        pred.append(clf.predict(takes[i].A)[0])
    per: dict[str, Any] = {}
    for c in CLASSES:
        idx = [i for i, lab in enumerate(labels) if lab == c]
        if not idx:
            continue
        wrong = [{"take": takes[i].source, "taken_for": pred[i]} for i in idx if pred[i] != c]
        per[c] = {"takes": len(idx), "accuracy": 1.0 - len(wrong) / len(idx), "confused": wrong}
    scored = [p == lab for p, lab in zip(pred, labels)]
    return {"accuracy": float(np.mean(scored)) if scored else float("nan"), "per_action": per}


def advice(cv: Mapping[str, Any], takes_per_action: Mapping[str, int], min_takes: int = 3) -> list[str]:
    """What to re-record: missing or too few takes, and actions the CV gets wrong."""
    out = []
    for a in ACTIONS:
        n = takes_per_action.get(a, 0)
        if n == 0:
            out.append(f"{a}: no takes; record {min_takes} (the profile cannot recognise it)")
        elif n < min_takes:
            out.append(f"{a}: only {n} take(s); record {min_takes - n} more")
    for a, r in cv.get("per_action", {}).items():
        if r["accuracy"] >= WEAK_ACCURACY:
            continue
        others = ", ".join(sorted({str(w["taken_for"]) for w in r["confused"]}))
        if a == "other":
            out.append(f"other: {r['accuracy']:.0%} of the room and speech takes recognised as "
                       f"not an action (taken for {others}): record more ordinary speech")
        else:
            takes = ", ".join(w["take"] for w in r["confused"])
            out.append(f"{a}: weak ({r['accuracy']:.0%} of its takes recognised; taken for {others}): "
                       f"re-record {takes}, each a clear {a}, or add takes")
    return out


def room_thresholds(noise_energy_db: np.ndarray | None, voice_energy_db: Sequence[np.ndarray],
                    base: Mapping[str, float], margin_db: float = 3.0) -> dict[str, Any]:
    """The detector's on/off thresholds for this room and voice, from the front end's energy
    column (dB above the tracked floor) of the room-noise take and of the voice takes.

    The onset threshold clears the room's own fluctuation (its 99th percentile above the
    detector's floor percentile, plus ``margin_db``) but stays under half the median loudness
    (90th percentile) of the speaker's events above that floor, so a quiet voice in a quiet room still starts an event and a noisy room
    does not; the offset threshold keeps the configured on/off ratio.
    """
    on0 = float(base.get("on_db", 8.0))
    off0 = float(base.get("off_db", 4.0))
    pct = float(base.get("floor_percentile", 20.0))
    info: dict[str, Any] = {}
    lo = 0.5 * on0
    floor = 0.0  # the front end's energy is relative to its own tracked floor
    if noise_energy_db is not None and len(noise_energy_db) >= 10:
        e = np.asarray(noise_energy_db, float)
        floor = float(np.percentile(e, pct))  # where the detector's floor settles in this room
        spread = float(np.percentile(e, 99)) - floor
        info["noise_spread_db"] = spread
        lo = max(lo, spread + margin_db)
    hi = float("inf")
    peaks = [float(np.percentile(v, 90)) - floor for v in voice_energy_db if len(v) >= 3]
    if peaks:
        info["voice_peak_median_db"] = float(np.median(peaks))
        hi = 0.5 * info["voice_peak_median_db"]
    on = float(np.clip(on0, lo, max(lo, hi)))
    info.update({"on_db": on, "off_db": on * off0 / on0})
    return info


def train_profile(takes: Sequence[Take], *, name: str, bank: Any, fps: float, sr: int,
                  noise_energy_db: np.ndarray | None = None, base_detect: Mapping[str, float] | None = None
                  ) -> tuple[ActionClassifier, dict[str, Any], dict[str, float], dict[str, Any]]:
    """(classifier on every take, report, detector overrides, room info) for ``takes``."""
    if len({t.label for t in takes}) < 2:
        raise InputError(f"need takes of at least two labels to enroll, got {sorted({t.label for t in takes})}",
                         field="takes")
    n_classes = len({t.label for t in takes})
    if len(takes) <= n_classes:
        raise InputError(f"{len(takes)} usable takes for {n_classes} classes: record at least two "
                         "takes of some of them", field="takes")
    features = bank.features
    clf = ActionClassifier(fps=fps, sr=sr, features=features).fit([t.A for t in takes],
                                                                  [t.label for t in takes])
    counts = {c: sum(t.label == c for t in takes) for c in CLASSES}
    cv = cross_validate_takes(takes, fps, sr, features)
    voice = [t.A[:, 0] * _DB for t in takes if t.label in ACTIONS]
    room = room_thresholds(noise_energy_db, voice, base_detect or {})
    detect = {"on_db": room["on_db"], "off_db": room["off_db"]}
    report = {"takes": counts, "cv": cv, "advice": advice(cv, counts)}
    return clf, report, detect, room
