"""The model bank (PAPER_NOTES steps 10–11): several AVHMMs, per person × action, per action or
per person; new audio is scored under each audio HMM (forward log-likelihood), the best model
synthesises, and the same scores classify the action.

On disk a bank is one ``nsa.io.arrayfile`` of kind ``nsa-bank`` (``bank.npz``, or any ``.npz``
name): every model's arrays under ``m<i>.hmm.``, the shared preprocessor's once under ``prep.``,
and a record of the mode, feature settings, rates and each model's name, labels,
hyper-parameters and training-data hash. Training lives in ``nsa.hmm.train``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nsa.errors import InputError, ModelFileError
from nsa.features import MfccConfig, check_front_end, front_end_record
from nsa.hmm import viterbi
from nsa.hmm.avhmm import AVHMM
from nsa.hmm.modelfile import FORMAT as MODEL_FORMAT
from nsa.hmm.modelfile import (build_model, build_preprocessor, data_sha256, load_model,
                               model_arrays, model_params, sub_arrays)
from nsa.hmm.synth import SynthOptions, Synthesizer
from nsa.hmm.takes import audio_features
from nsa.io.arrayfile import load_arrays, read_kind, save_arrays
from nsa.markers import ACTIONS

log = logging.getLogger(__name__)

# what rebuilds a bank file of another front end (nsa.features.check_front_end's last words)
RETRAIN_BANK = "retrain it (nsa train DATA -o FILE; an adapted bank: then nsa adapt it again)"
BANK_FORMAT = "nsa-bank"
BANK_VERSION = 2  # 1 was a folder of bank.json + one model file per entry
BANK_FILE = "bank.npz"
MODES = ("person-action", "action", "person")
MODE_ALIASES = {"bank": "person-action"}


@dataclass(frozen=True)
class AdaptationClips:
    """The labelled clips ``nsa adapt`` adapted a bank to, as front-end frames: clip ``i`` is
    ``frames[sum(lengths[:i]):][:lengths[i]]`` with label ``labels[i]`` (an action). Stored in the
    adapted bank so that its default action classifier (``nsa.hmm.bank_classifier``) is trained
    on the user's own voice (file arrays ``adapt.frames``, ``adapt.lengths``; record
    ``adaptation.labels``)."""

    frames: np.ndarray
    lengths: np.ndarray
    labels: tuple[str, ...]

    def clips(self) -> list[tuple[np.ndarray, str]]:
        ends = np.cumsum(self.lengths)
        return [(self.frames[b - n:b], lab) for n, b, lab in zip(self.lengths, ends, self.labels)]

    @classmethod
    def from_clips(cls, clips: Sequence[tuple[np.ndarray, str]]) -> AdaptationClips:
        return cls(np.concatenate([np.asarray(A, dtype=float) for A, _ in clips]),
                   np.array([len(A) for A, _ in clips], dtype=np.int64), tuple(lab for _, lab in clips))

    @classmethod
    def from_file(cls, data: dict[str, np.ndarray], labels: Any, dim: int, path: Path) -> AdaptationClips:
        frames, lengths = data.get("adapt.frames"), data.get("adapt.lengths")
        names = tuple(labels) if isinstance(labels, list) else ()
        ok = (frames is not None and lengths is not None and isinstance(labels, list)
              and frames.ndim == 2 and frames.shape[1] == dim and frames.dtype.kind == "f"
              and np.isfinite(frames).all() and lengths.ndim == 1 and lengths.dtype.kind in "iu"
              and len(lengths) == len(names) and (lengths > 0).all() and int(lengths.sum()) == len(frames)
              and all(lab in ACTIONS for lab in names))
        if not ok or frames is None or lengths is None:
            raise ModelFileError("malformed adaptation clips: expected adapt.frames (N, "
                                 f"{dim}) finite, adapt.lengths summing to N and one action label per clip",
                                 path=path, field="adaptation")
        return cls(frames, lengths, names)


@dataclass
class BankEntry:
    name: str
    model: AVHMM
    person: str | None = None
    action: str | None = None
    sex: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)


class Bank:
    """Named AVHMMs sharing one preprocessor and one audio feature setting."""

    def __init__(self, entries: Sequence[BankEntry], preprocessor: Any, features: MfccConfig,
                 sr: int = 48000, fps: float = 60.0, mode: str = "person-action",
                 adaptation: AdaptationClips | None = None):
        if not entries:
            raise InputError("a bank needs at least one model", field="entries")
        self.entries = {e.name: e for e in entries}
        self.preprocessor = preprocessor
        self.features = features
        self.sr = int(sr)
        self.fps = float(fps)
        self.mode = mode
        self.adaptation = adaptation

    def __len__(self) -> int:
        return len(self.entries)

    @property
    def names(self) -> list[str]:
        return list(self.entries)

    def model(self, name: str) -> AVHMM:
        if name not in self.entries:
            import difflib

            close = difflib.get_close_matches(name, self.names, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise InputError(f"no model {name!r} in the bank{hint}", field="name")
        return self.entries[name].model

    def audio_features(self, samples: np.ndarray, sr: int | None = None) -> np.ndarray:
        """MFCCs of mono samples at the bank's rate, with the bank's feature settings."""
        if sr is not None and sr != self.sr:
            from nsa.io.audio import resample

            samples = resample(samples, sr, self.sr)
        return audio_features(samples, self.sr, self.fps, self.features)

    # -- selection ---------------------------------------------------------------------------
    def score(self, A: np.ndarray, names: Sequence[str] | None = None) -> dict[str, float]:
        """Forward log-likelihood of ``A`` under every (or the named) model's audio HMM: the
        same numbers as each ``AVHMM.score``, the models of one size in one batched recursion."""
        names = list(names or self.names)
        by_size: dict[int, list[str]] = {}
        for n in names:
            by_size.setdefault(self.model(n).n_states, []).append(n)
        out: dict[str, float] = {}
        for group in by_size.values():
            models = [self.model(n) for n in group]
            params = [m.log_params() for m in models]
            ll = viterbi.forward_logprobs(np.stack([p[0] for p in params]),
                                          np.stack([p[1] for p in params]),
                                          np.stack([m.audio_log_frameprob(A) for m in models]))
            out.update(zip(group, ll.tolist()))
        return {n: out[n] for n in names}

    @staticmethod
    def _best(scores: dict[str, float]) -> tuple[str, float]:
        ranked = sorted(scores.items(), key=lambda kv: kv[1], reverse=True)
        margin = ranked[0][1] - ranked[1][1] if len(ranked) > 1 else float("inf")
        return ranked[0][0], float(margin)

    def select(self, A: np.ndarray, names: Sequence[str] | None = None) -> tuple[str, float]:
        """The best-scoring model and its log-likelihood margin over the runner-up (inf if alone)."""
        return self._best(self.score(A, names))

    def classify_action(self, A: np.ndarray) -> tuple[str, float]:
        """The action of the best model for each action; margin to the best other action."""
        per_action: dict[str, float] = {}
        for name, s in self.score(A).items():
            act = self.entries[name].action
            if act is None:
                raise InputError(f"model {name!r} has no action label (a per-person bank cannot "
                                 "classify actions)", field="action")
            per_action[act] = max(per_action.get(act, -np.inf), s)
        return self._best(per_action)

    def synthesizer(self, name: str, options: SynthOptions | None = None) -> Synthesizer:
        return Synthesizer(self.model(name), self.preprocessor, options)

    def synthesize(self, A: np.ndarray, options: SynthOptions | None = None) -> tuple[np.ndarray, str, float]:
        """Markers ``(T, 30, 3)`` from the best model, with its name and selection margin."""
        name, margin = self.select(A)
        return self.synthesizer(name, options).synthesize(A), name, margin

    # -- files -------------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the bank as one file (an ``nsa.io.arrayfile``, atomically): ``path`` itself when
        it ends in .npz, else ``path/bank.npz``. Returns the file written."""
        path = Path(path)
        file = path if path.suffix == ".npz" else path / BANK_FILE
        arrays: dict[str, np.ndarray] = {}
        models = []
        for i, (name, e) in enumerate(self.entries.items()):
            arrays.update({f"m{i}.{k}": v for k, v in model_arrays(e.model).items()})
            models.append({"name": name, "person": e.person, "action": e.action, "sex": e.sex,
                           "params": model_params(e.model), "data_sha256": data_sha256(e.model),
                           "meta": e.meta})
        if self.preprocessor is not None:
            arrays.update({f"prep.{k}": np.asarray(v)
                           for k, v in self.preprocessor.to_arrays().items()})
        record = {"mode": self.mode, "features": front_end_record(self.features), "sr": self.sr,
                  "fps": self.fps, "models": models}
        if self.adaptation is not None:
            arrays["adapt.frames"] = self.adaptation.frames
            arrays["adapt.lengths"] = self.adaptation.lengths
            record["adaptation"] = {"labels": list(self.adaptation.labels)}
        # Stored, not deflated: the training frames' markers barely compress (55 -> 50 MB for the
        # default bank) and inflating them was two thirds of loading it (1.0 s -> 0.3 s).
        return save_arrays(file, BANK_FORMAT, BANK_VERSION, arrays, record, compress=False)

    def save_as(self, output: str | Path) -> dict[str, Any]:
        """``save``, and the summary ``nsa train`` prints."""
        file = self.save(output)
        return {"output": str(output), "file": str(file), "mode": self.mode, "models": len(self),
                "names": self.names,
                "train_seconds": float(sum(e.meta.get("train_seconds", 0.0)
                                           for e in self.entries.values())),
                # "skull" (aligned per frame) or "none" (takes already in head space); null for tracks
                "alignment": getattr(self.preprocessor, "align_", None)}

    @classmethod
    def load(cls, path: str | Path) -> Bank:
        """A bank file, a folder holding ``bank.npz``, or a single model file as a one-model bank."""
        path = Path(path)
        if path.is_dir():
            if not (path / BANK_FILE).is_file():
                old = (path / "bank.json").is_file()
                raise ModelFileError(
                    "a bank folder of an older nsa version (bank.json): retrain it with `nsa train`"
                    if old else f"no {BANK_FILE}: not a bank folder (train one with `nsa train`)",
                    path=path)
            path = path / BANK_FILE
        if path.is_file() and read_kind(path) == MODEL_FORMAT:
            model, prep, meta = load_model(path)
            entry = BankEntry(meta.get("name", path.stem), model, meta.get("person"),
                              meta.get("action"), meta.get("sex"))
            return cls([entry], prep, check_front_end(meta.get("features"), path, RETRAIN_BANK,
                                                      meta.get("sr", 48000), meta.get("fps", 60.0)),
                       meta.get("sr", 48000), meta.get("fps", 60.0), "single")
        record, data = load_arrays(path, BANK_FORMAT, BANK_VERSION, what="bank file")
        try:
            entries = [BankEntry(item["name"], build_model(item["params"],
                                                           sub_arrays(data, f"m{i}.hmm."), path),
                                 item.get("person"), item.get("action"), item.get("sex"),
                                 dict(item.get("meta") or {}))
                       for i, item in enumerate(record["models"])]
            features = check_front_end(record.get("features"), path, RETRAIN_BANK,
                                       record.get("sr", 48000), record.get("fps", 60.0))
        except (KeyError, TypeError, ValueError, AttributeError, InputError) as e:
            if isinstance(e, ModelFileError):
                raise
            raise ModelFileError(f"missing or malformed bank record: {e}", path=path,
                                 field="models") from e
        if not entries:
            raise ModelFileError("the bank lists no models", path=path, field="models")
        adaptation = None
        if "adaptation" in record or "adapt.frames" in data:
            info = record.get("adaptation")
            adaptation = AdaptationClips.from_file(data, info.get("labels") if isinstance(info, dict) else None,
                                                   entries[0].model.n_audio_features_, path)
        try:
            return cls(entries, build_preprocessor(sub_arrays(data, "prep."), path), features,
                       record.get("sr", 48000), record.get("fps", 60.0), record.get("mode", "?"),
                       adaptation)
        except (TypeError, ValueError, OverflowError) as e:  # found by the content fuzz: "sr": null
            raise ModelFileError(f"malformed bank record: {e}", path=path, field="sr") from e
