"""The model bank (PAPER_NOTES steps 10–11): several AVHMMs, per person × action, per action or
per person; new audio is scored under each audio HMM (forward log-likelihood), the best model
synthesises, and the same scores classify the action.

On disk a bank is a folder: ``bank.json`` (format version, mode, feature settings, and each
model's name, labels, file and SHA-256) plus one self-contained model file per entry.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nsa.errors import InputError, ModelFileError
from nsa.features import MfccConfig
from nsa.hmm.avhmm import AVHMM
from nsa.hmm.modelfile import load_model, save_model
from nsa.hmm.takes import PreparedTake, audio_features, features_config, prepare_takes
from nsa.io.atomic import write_text
from nsa.io.jsonable import read_record

log = logging.getLogger(__name__)

BANK_FORMAT = "nsa-bank"
BANK_VERSION = 1
MODES = ("person-action", "action", "person")
MODE_ALIASES = {"bank": "person-action"}


@dataclass
class BankEntry:
    name: str
    model: AVHMM
    person: str | None = None
    action: str | None = None
    sex: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)


def group_key(take: PreparedTake, mode: str) -> tuple[str, str | None, str | None]:
    """(model name, person, action) of the model a take trains under ``mode``."""
    if mode == "person-action":
        return f"{take.performer}_{take.action}", take.performer, take.action
    if mode == "action":
        return take.action, None, take.action
    if mode == "person":
        return take.performer, take.performer, None
    raise InputError(f"unknown mode {mode!r}; expected one of {', '.join(MODES)}", field="mode")


def hmm_params(overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """AVHMM hyper-parameters from ``[hmm]`` of config/model.toml, with ``overrides`` on top."""
    from nsa.hmm.synth import load_model_config

    params = dict(load_model_config().get("hmm", {}))
    params.update(overrides or {})
    return params


def _fit_one(name: str, V_list: list[np.ndarray], A_list: list[np.ndarray],
             params: dict[str, Any]) -> tuple[str, AVHMM, float]:
    t0 = time.perf_counter()
    model = AVHMM(**params).fit(V_list, A_list)
    return name, model, time.perf_counter() - t0


def fit_models(takes: Sequence[PreparedTake], mode: str, params: dict[str, Any],
               n_jobs: int = 1) -> list[BankEntry]:
    """One AVHMM per group of ``takes`` under ``mode``, in parallel processes when n_jobs > 1."""
    mode = MODE_ALIASES.get(mode, mode)
    groups: dict[str, list[PreparedTake]] = {}
    labels: dict[str, tuple[str | None, str | None]] = {}
    for tk in takes:
        name, person, action = group_key(tk, mode)
        groups.setdefault(name, []).append(tk)
        labels[name] = (person, action)
    jobs = [(n, [t.V for t in g], [t.A for t in g], params) for n, g in sorted(groups.items())]
    if n_jobs == 1 or len(jobs) == 1:
        fitted = [_fit_one(*j) for j in jobs]
    else:
        from joblib import Parallel, delayed

        fitted = Parallel(n_jobs=n_jobs)(delayed(_fit_one)(*j) for j in jobs)
    entries = []
    for name, model, seconds in fitted:
        person, action = labels[name]
        sexes = sorted({t.sex for t in groups[name]})
        entries.append(BankEntry(name, model, person, action, sexes[0] if len(sexes) == 1 else None,
                                 {"train_seconds": seconds,
                                  "takes": [t.take_id for t in groups[name]]}))
    return entries


class Bank:
    """Named AVHMMs sharing one preprocessor and one audio feature setting."""

    def __init__(self, entries: Sequence[BankEntry], preprocessor: Any, features: MfccConfig,
                 sr: int = 48000, fps: float = 60.0, mode: str = "person-action"):
        if not entries:
            raise InputError("a bank needs at least one model", field="entries")
        self.entries = {e.name: e for e in entries}
        self.preprocessor = preprocessor
        self.features = features
        self.sr = int(sr)
        self.fps = float(fps)
        self.mode = mode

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
        """Forward log-likelihood of ``A`` under every (or the named) model's audio HMM."""
        return {n: self.model(n).score(A) for n in (names or self.names)}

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

    def synthesizer(self, name: str, options: Any = None):
        from nsa.hmm.synth import Synthesizer

        return Synthesizer(self.model(name), self.preprocessor, options)

    def synthesize(self, A: np.ndarray, options: Any = None) -> tuple[np.ndarray, str, float]:
        """Markers ``(T, 30, 3)`` from the best model, with its name and selection margin."""
        name, margin = self.select(A)
        return self.synthesizer(name, options).synthesize(A), name, margin

    # -- files -------------------------------------------------------------------------------
    def save(self, folder: str | Path) -> Path:
        """Write every model file, then ``bank.json`` last (so a bank is complete or absent)."""
        from dataclasses import asdict

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        index = []
        for name, e in self.entries.items():
            path = folder / f"{name}.npz"
            meta = {"name": name, "person": e.person, "action": e.action, "sex": e.sex,
                    "features": asdict(self.features), "sr": self.sr, "fps": self.fps,
                    **e.meta}
            save_model(path, e.model, self.preprocessor, meta)
            index.append({"name": name, "file": path.name, "person": e.person, "action": e.action,
                          "sex": e.sex, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()})
        record = {"format": BANK_FORMAT, "format_version": BANK_VERSION, "mode": self.mode,
                  "features": asdict(self.features), "sr": self.sr, "fps": self.fps,
                  "models": index}
        write_text(folder / "bank.json", json.dumps(record, indent=2, sort_keys=True))
        return folder

    def save_as(self, output: str | Path) -> dict[str, Any]:
        """``save`` to a folder, or to one model file when ``output`` ends in .npz (one model only)."""
        from dataclasses import asdict

        output = Path(output)
        if output.suffix == ".npz":
            if len(self) != 1:
                raise InputError(f"{len(self)} models cannot go in one .npz file; give a folder "
                                 "or train with --mode action on a one-action data set",
                                 path=output)
            (name, e), = self.entries.items()
            save_model(output, e.model, self.preprocessor,
                       {"name": name, "person": e.person, "action": e.action, "sex": e.sex,
                        "features": asdict(self.features), "sr": self.sr, "fps": self.fps, **e.meta})
        else:
            self.save(output)
        return {"output": str(output), "mode": self.mode, "models": len(self),
                "names": self.names,
                "train_seconds": float(sum(e.meta.get("train_seconds", 0.0)
                                           for e in self.entries.values()))}

    @classmethod
    def load(cls, folder: str | Path) -> Bank:
        """A bank folder, or a single model file as a one-model bank."""
        folder = Path(folder)
        if folder.is_file():
            model, prep, meta = load_model(folder)
            entry = BankEntry(meta.get("name", folder.stem), model, meta.get("person"),
                              meta.get("action"), meta.get("sex"))
            return cls([entry], prep, MfccConfig.from_mapping(meta.get("features", {})),
                       meta.get("sr", 48000), meta.get("fps", 60.0), "single")
        index_path = folder / "bank.json"
        if not index_path.is_file():
            raise ModelFileError("no bank.json: not a bank folder (train one with `nsa train`)",
                                 path=folder)
        record = read_record(index_path, BANK_FORMAT, BANK_VERSION)
        entries, prep, prep_key = [], None, None
        for item in record.get("models", []):
            path = folder / item["file"]
            if not path.is_file():
                raise ModelFileError("model file listed in bank.json is missing", path=path)
            if hashlib.sha256(path.read_bytes()).hexdigest() != item["sha256"]:
                raise ModelFileError("file does not match the hash in bank.json (modified or "
                                     "replaced?)", path=path, field="sha256")
            model, p, meta = load_model(path)
            key = None if p is None else hashlib.sha256(p.pca_.components_.tobytes()).hexdigest()
            if prep is None:
                prep, prep_key = p, key
            elif key != prep_key:
                raise ModelFileError("models of one bank must share a preprocessor", path=path)
            entries.append(BankEntry(item["name"], model, item.get("person"), item.get("action"),
                                     item.get("sex"), {k: v for k, v in meta.items()
                                                       if k in ("train_seconds", "takes")}))
        if not entries:
            raise ModelFileError("bank.json lists no models", path=index_path, field="models")
        return cls(entries, prep, MfccConfig.from_mapping(record.get("features", {})),
                   record.get("sr", 48000), record.get("fps", 60.0), record.get("mode", "?"))


def fit_preprocessor(takes: Sequence[Any], variance: float | None = None) -> Any:
    """The preprocessor of config/model.toml's ``[pca]`` section, fitted on ``takes``."""
    from nsa.prep.pipeline import Preprocessor
    from nsa.hmm.synth import load_model_config

    cfg = dict(load_model_config().get("pca", {}))
    if variance is not None:
        cfg["variance"] = variance
    return Preprocessor(**cfg).fit(takes)


def train_bank(dataset: Any, mode: str = "person-action", n_states: int = 10, seed: int = 0,
               *, records: Sequence[Any] | None = None, n_jobs: int = 2,
               params: dict[str, Any] | None = None) -> Bank:
    """Train a bank on a ``nsa.dataset.Dataset`` (or the given subset of its ``records``)."""
    mode = MODE_ALIASES.get(mode, mode)
    if mode not in MODES:
        raise InputError(f"unknown mode {mode!r}; expected one of {', '.join(MODES)} or bank",
                         field="mode")
    takes = dataset.load_takes(records)
    if not takes:
        raise InputError("no takes to train on", field="records")
    prep = fit_preprocessor(takes)
    cfg = features_config()
    prepared = prepare_takes(takes, prep, cfg)
    p = hmm_params({"n_states": n_states, "random_state": seed, **(params or {})})
    entries = fit_models(prepared, mode, p, n_jobs=n_jobs)
    return Bank(entries, prep, cfg, sr=takes[0].sr, fps=takes[0].fps, mode=mode)


DEFAULT_BANK_STATES = 10
# One EM run per model: the protocol's three restarts would triple the demo's first-run training
# time (the demo has about two minutes for corpus, bank and everything else).
DEFAULT_BANK_PARAMS = {"n_restarts": 1}


def default_bank(n_states: int = DEFAULT_BANK_STATES, mode: str = "person-action", *,
                 performers: int = 8, takes: int = 8, seed: int = 0) -> Bank:
    """The bank trained on ``nsa.corpus.default_corpus(performers, takes, seed)``, cached under
    ``nsa.paths.cache_dir()`` (keyed by the corpus manifest and generator record, mode, K and config/model.toml)."""
    from nsa.corpus import default_corpus
    from nsa.dataset import Dataset
    from nsa.paths import cache_dir
    from nsa.hmm.synth import MODEL_CONFIG

    corpus = Path(default_corpus(performers=performers, takes=takes, seed=seed))
    # corpus.json carries the generator version and parameters: the manifest alone is the same
    # across generator versions, and a bank trained on an older corpus must not be reused.
    h = hashlib.sha256((corpus / "manifest.csv").read_bytes())
    h.update((corpus / "corpus.json").read_bytes())
    h.update(MODEL_CONFIG.read_bytes())
    folder = cache_dir() / f"bank-{mode}-K{n_states}-{h.hexdigest()[:12]}"
    if (folder / "bank.json").is_file():
        try:
            return Bank.load(folder)
        except ModelFileError as e:
            log.warning("cached bank unusable (%s); retraining", e)
    log.info("training the default bank (%s, K=%d) on %s", mode, n_states, corpus)
    bank = train_bank(Dataset.load(corpus), mode, n_states, seed, params=DEFAULT_BANK_PARAMS)
    bank.save(folder)
    return bank
