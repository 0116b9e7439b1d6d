"""The default bank's audio emissions widened to the voice world: what replay and live use with
no profile and no ``--model``.

The default bank's 32 models are trained on the corpus's 8 voices. On real voices most loud
voiced frames lie outside every state's audio Gaussian (docs/results/real_voices.md: 71 % of
the frames more than 10 nats above the floor are beyond the chosen model's 1e-6 chi-square
level, 5 % of those within 1 nat of it; every cepstral dimension contributes), so a third of
a real event's frames are out of distribution and replay falls back to state means on many
events. The corpus must stay as it is (the bank's motion, T1-T3), so instead the audio side is
MAP-adapted (``nsa.hmm.adapt``, the same as ``nsa adapt``) to the voice world's events
(``nsa.corpus.voice_world``): ``ADAPT_SPEAKERS`` of its speakers, each action's clips adapting
that action's models, one EM pass. The visual side is untouched; the result is an ordinary
bank, without the world's clips as ``adaptation`` (the default classifier, trained on the
unadapted bank, stays the one choice).

Cached under ``nsa.paths.cache_dir()``, keyed by the bank's front end and models' training data,
the world's key and the adaptation settings.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any

from nsa.features import front_end_record
from nsa.hmm.bank_classifier import WORLD_SPEAKERS, bank_actions, cached_world_clips
from nsa.hmm.modelfile import data_sha256

log = logging.getLogger(__name__)

ADAPT_SPEAKERS = 16  # 64 clips, one EM pass: ~8 s on 2 cores under load (docs/results/real_voices.md)
ADAPT_ITER = 1


def world_bank_path(bank: Any, speakers: int = ADAPT_SPEAKERS, n_iter: int = ADAPT_ITER,
                    world_speakers: int = WORLD_SPEAKERS, version: int | None = None) -> Path:
    """Where ``world_adapted`` caches ``bank`` adapted to the world: keyed by the world, the bank's
    front end (the file records it and the adapted bank computes its features with it: a bank of
    another front end must never be served, even where its training frames came out the same) and
    every model's training data (``data_sha256``)."""
    from nsa.corpus.versions import WORLD_VERSION
    from nsa.hmm.adapt import RELEVANCE
    from nsa.paths import cache_dir

    world = f"world v{version or WORLD_VERSION} n{speakers}/{world_speakers}"
    h = hashlib.sha256(f"{world} it{n_iter} r{RELEVANCE} ".encode())
    h.update(json.dumps(front_end_record(bank.features), sort_keys=True).encode())
    for name, e in bank.entries.items():
        h.update(f"{name}:{e.action}:{data_sha256(e.model)};".encode())
    return cache_dir() / f"bank-world-{h.hexdigest()[:16]}.npz"


def world_adapted(bank: Any, speakers: int = ADAPT_SPEAKERS, n_iter: int = ADAPT_ITER,
                  world_speakers: int = WORLD_SPEAKERS, version: int | None = None) -> Any:
    """``bank`` with its audio emissions MAP-adapted to the first ``speakers`` speakers' events
    of the ``world_speakers``-speaker voice world (module docstring; the default classifier's
    world, so its cached events serve both), cached; ``bank`` itself when it has models of fewer
    than two actions or carries a user's adaptation clips. ``version``: the world's (None: the
    shipped ``WORLD_VERSION``)."""
    from nsa.hmm.adapt import adapt_bank_features
    from nsa.hmm.bank import Bank

    actions = bank_actions(bank)
    if len(actions) < 2 or bank.adaptation is not None:
        return bank
    from nsa.paths import load_cached

    cached, path = load_cached(world_bank_path(bank, speakers, n_iter, world_speakers, version), Bank.load,
                               "world-adapted bank")  # a newer nsa's file: kept, this nsa's own beside it
    if cached is not None:
        return cached
    X, y, groups = cached_world_clips(actions, bank.sr, bank.fps, bank.features, world_speakers, version=version)
    keep = {f"W{i + 1:03d}" for i in range(speakers)}
    clips = [(A, lab) for A, lab, g in zip(X, y, groups) if g in keep]
    log.info("adapting the default bank's audio to %d voice-world clips", len(clips))
    adapted = adapt_bank_features(bank, clips, n_iter=n_iter)
    out = Bank(list(adapted.entries.values()), bank.preprocessor, bank.features, bank.sr, bank.fps, bank.mode)
    out.save(path)
    return out
