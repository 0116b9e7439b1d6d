"""Training a bank (PAPER_NOTES steps 4–7, 10): the preprocessor and one AVHMM per group of
takes, with the hyper-parameters of config/model.toml; and the default bank, trained once on the
default synthetic corpus and cached."""

from __future__ import annotations

import hashlib
import inspect
import json
import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any


from nsa.config import MODEL_CONFIG, load_model_config
from nsa.errors import InputError
from nsa.features import front_end_record
from nsa.hmm.avhmm import AVHMM
from nsa.hmm.bank import BANK_FILE, MODE_ALIASES, MODES, Bank, BankEntry
from nsa.hmm.takes import PreparedTake, features_config, prepare_takes
from nsa.prep.pipeline import Preprocessor
from nsa.prep.tracks import TracksPreprocessor, take_channels
from nsa.parallel import run_tasks

log = logging.getLogger(__name__)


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
    params = dict(load_model_config()["hmm"])
    params.update(overrides or {})
    return params


def _fit_one(name: str, takes: list[PreparedTake], params: dict[str, Any]) -> tuple[str, AVHMM, float]:
    t0 = time.perf_counter()
    heads = [t.head for t in takes]
    model = AVHMM(**params).fit(
        [t.V for t in takes], [t.A for t in takes],
        head=None if any(h is None for h in heads) else heads,
        # the full-resolution passenger stream is the markers' (tracks takes, (T, C, 1), have none)
        markers=[t.X.reshape(len(t.X), -1) for t in takes] if takes[0].X.shape[-1] == 3 else None)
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
    jobs = [(n, g, params) for n, g in sorted(groups.items())]
    fitted = run_tasks([(_fit_one, j) for j in jobs], n_jobs, f"training {len(jobs)} models")
    entries = []
    for name, model, seconds in fitted:
        person, action = labels[name]
        sexes = sorted({t.sex for t in groups[name]})
        entries.append(BankEntry(name, model, person, action, sexes[0] if len(sexes) == 1 else None,
                                 {"train_seconds": seconds,
                                  "takes": [t.take_id for t in groups[name]]}))
    return entries


def fit_preprocessor(takes: Sequence[Any], variance: float | None = None) -> Any:
    """The preprocessor of config/model.toml's ``[pca]`` section, fitted on ``takes``: a
    ``Preprocessor`` for marker takes, a ``TracksPreprocessor`` (no alignment) for tracks takes."""
    cfg = dict(load_model_config()["pca"])
    if variance is not None:
        cfg["variance"] = variance
    if take_channels(takes) is not None:
        return TracksPreprocessor(cfg["variance"], cfg.get("reference"), cfg.get("max_components")).fit(takes)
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
# Bump when the same corpus, config and options would train another bank: the EM or its kernels
# (nsa.hmm.avhmm, gauss, viterbi), the preprocessor (nsa.prep), how takes are read and prepared.
# default_bank's cache key holds it, so an upgraded nsa never loads a bank the old code trained;
# tests/nsa/hmm/test_cache_versions.py records that code's fingerprint under this number and
# fails when the code changes and the number does not.
BANK_VERSION = 1


def _resolved(cls: Any, kwargs: dict[str, Any]) -> dict[str, Any]:
    """``kwargs`` with ``cls``'s own defaults for what they leave out: what ``cls(**kwargs)`` runs with."""
    bound = inspect.signature(cls).bind(**kwargs)
    bound.apply_defaults()
    return dict(bound.arguments)


def training_record(n_states: int = DEFAULT_BANK_STATES, mode: str = "person-action", seed: int = 0,
                    motion: str = "markers") -> dict[str, Any]:
    """What ``default_bank`` trains with besides the corpus, every option resolved (config/model.toml
    over the code's defaults, ``DEFAULT_BANK_PARAMS``): a default changed in the code, not only in
    the config, gives another cache key. A tracks bank's (``motion``) records its own preprocessor
    (``fit_preprocessor``); the markers bank's record is what it was."""
    hmm = hmm_params({"n_states": n_states, "random_state": seed, **DEFAULT_BANK_PARAMS})
    pca = dict(load_model_config()["pca"])
    record = {"bank_version": BANK_VERSION, "mode": MODE_ALIASES.get(mode, mode),
              "features": front_end_record(features_config()), "hmm": _resolved(AVHMM, hmm),
              "pca": _resolved(Preprocessor, pca)}
    if motion != "markers":
        record.update(motion=motion, pca=_resolved(TracksPreprocessor, {
            "variance": pca["variance"], "reference": pca.get("reference"),
            "max_components": pca.get("max_components")}))
    return record


def default_bank_folder(corpus: Path, n_states: int = DEFAULT_BANK_STATES,
                        mode: str = "person-action", seed: int = 0, motion: str = "markers") -> Path:
    """Where ``default_bank`` caches the bank trained on ``corpus``: keyed by what the corpus holds,
    config/model.toml and ``training_record`` (the code's version and every resolved option)."""
    from nsa.paths import cache_dir

    h = hashlib.sha256(corpus_key(corpus).encode())
    h.update(MODEL_CONFIG.read_bytes())
    h.update(json.dumps(training_record(n_states, mode, seed, motion), sort_keys=True).encode())
    kind = "" if motion == "markers" else f"{motion}-"
    return cache_dir() / f"bank-{kind}{mode}-K{n_states}-{h.hexdigest()[:12]}"


# corpus.json fields that record how a build went, not what it made: a key that read them would
# differ between two builds of the same corpus (another machine, a rebuilt cache).
BUILD_RECORD_FIELDS = ("build_seconds",)


def corpus_key(corpus: Path) -> str:
    """SHA-256 of what a corpus holds: its manifest and ``corpus.json`` (the generator version,
    parameters, performers and every take's draws: the manifest alone is the same across
    generator versions) without ``BUILD_RECORD_FIELDS``, so identical builds share one key."""
    try:
        meta = json.loads((corpus / "corpus.json").read_text())
    except ValueError as e:
        raise InputError(f"corpus.json is not JSON ({e})", path=corpus / "corpus.json") from e
    if not isinstance(meta, dict):
        raise InputError("corpus.json is not a JSON object", path=corpus / "corpus.json")
    h = hashlib.sha256((corpus / "manifest.csv").read_bytes())
    h.update(json.dumps({k: v for k, v in meta.items() if k not in BUILD_RECORD_FIELDS}, sort_keys=True).encode())
    return h.hexdigest()
# One EM run per model: the protocol's three restarts would triple the demo's first-run training
# time (the demo has about two minutes for corpus, bank and everything else).
DEFAULT_BANK_PARAMS = {"n_restarts": 1}


def default_bank(n_states: int = DEFAULT_BANK_STATES, mode: str = "person-action", *,
                 performers: int = 8, takes: int = 8, seed: int = 0, motion: str = "markers") -> Bank:
    """The bank trained on ``nsa.corpus.default_corpus(performers, takes, seed, motion=motion)``,
    cached under ``nsa.paths.cache_dir()`` (``default_bank_folder``: keyed by the corpus's content,
    config/model.toml, the training code's version and options). ``motion`` "tracks": the default
    blendshape bank (``DEFAULT_MODELS``)."""
    from nsa.corpus import default_corpus
    from nsa.dataset import Dataset
    from nsa.paths import build_lock, load_cached

    corpus = Path(default_corpus(performers=performers, takes=takes, seed=seed, motion=motion))
    folder = default_bank_folder(corpus, n_states, mode, seed, motion)
    with build_lock(folder):  # a second process waits, then loads what the first trained
        cached, file = load_cached(folder / BANK_FILE, Bank.load, "bank")  # a newer nsa's: kept, ours beside
        if cached is not None:
            return cached
        log.info("training the default %sbank (%s, K=%d) on %s: once, then cached (1-2 min on 2 cores, "
                 "longer under load)", "" if motion == "markers" else "blendshape ", mode, n_states, corpus)
        bank = train_bank(Dataset.load(corpus), mode, n_states, seed, params=DEFAULT_BANK_PARAMS)
        bank.save(file)
    return bank


# The default banks by the name MODEL takes (nsa synth, replay/live --model): the motion their
# corpus is made with. Both corpora hold the same audio, byte for byte (nsa.corpus.make draws a
# take's voice before its face, the tracker's noise from a generator of its own), so the tracks
# bank's training audio is the markers bank's, and the default classifier, keyed on that audio
# alone (``nsa.hmm.bank_classifier.classifier_path``), is one file for both: each bank asks for
# its own, and neither needs the other built.
DEFAULT_MODELS = {"default": "markers", "default-tracks": "tracks"}


def is_default_model(model: str | Path | None) -> bool:
    """Whether MODEL names a default bank (None: the default bank, as replay/live take no --model)."""
    return model is None or str(model) in DEFAULT_MODELS


def resolve_bank(model: str | Path | None) -> Bank:
    """The bank MODEL names: a default's name (``DEFAULT_MODELS``; None: ``default``), else a bank
    file or folder."""
    if not is_default_model(model):
        return Bank.load(model)  # type: ignore[arg-type]
    return default_bank(motion=DEFAULT_MODELS[str(model or "default")])
