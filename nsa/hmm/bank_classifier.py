"""The shipped default action classifier: trained on a bank's own training audio, no real data.

Without a speaker profile or ``--detector``, replay and live used to let the bank's likelihoods
pick the action. On real voices those rank voices, not actions: over the laugh/cry/sneeze/yawn
clips of ``../shared/data/nonverbal`` the per-action best log-likelihood of the default bank is
25 % right (chance), and pooling over performers (log-sum-exp or mean of an action's models)
gives 25-29 % (docs/results/real_voices.md). The action classifier's event statistics (envelope,
rhythm, cepstral summary; ``nsa.classify``) transfer better from synthetic to real voices, so the
default choice is a classifier fitted on the takes every bank already carries: each model's
training audio (``train_audio_`` split by ``lengths_``), labelled with the model's action, one
group per performer for the speaker-disjoint calibration.

Four classes only and no confidence floor (``max_false_reject=0``): generated non-target
sounds as ``other`` and the floor calibrated on synthetic folds made 91 % (floor) / 58 %
(``other`` class) of the real target clips ``other``. Open-set rejection is the profile's job
(``nsa enroll``) until the corpus sounds more like people.

A bank adapted by ``nsa adapt`` carries the labelled clips it was adapted to
(``Bank.adaptation``); when they cover two actions or more the classifier is trained on those
real clips instead: on ../shared/data/nonverbal, trained on one speaker-disjoint fold, it is
81-92 % right on the other (the synthetic takes added to them pull it down to 70 %).

The classifier is cached beside the default bank (``nsa.paths.cache_dir()``), keyed by the
models' training-data hashes, the adaptation clips, the front end and the clip-feature version.
"""

from __future__ import annotations

import hashlib
import logging
from typing import Any

import numpy as np

from nsa.classify import CLIP_FEATURES_VERSION, ActionClassifier
from nsa.errors import ModelFileError
from nsa.features import FRONT_END_VERSION
from nsa.hmm.modelfile import data_sha256
from nsa.io.arrayfile import array_sha256
from nsa.markers import ACTIONS

log = logging.getLogger(__name__)

CLASSIFIER_VERSION = 1  # bump when what the default classifier is trained on changes
MIN_CLIPS = 3  # clips an action needs to be learnt (LDA needs more samples than classes)


def training_clips(bank: Any) -> tuple[list[np.ndarray], list[str], list[str]]:
    """(front-end frames, action, group) to train on: the clips ``nsa adapt`` stored in the bank
    when they cover two actions or more (the user's voice; one group per clip), else every
    training take of the bank's action models (one group per performer)."""
    adapted = bank.adaptation.clips() if getattr(bank, "adaptation", None) is not None else []
    adapted = _learnable([(A, lab, f"adapt:{i}") for i, (A, lab) in enumerate(adapted)])
    if adapted:
        return [c[0] for c in adapted], [c[1] for c in adapted], [c[2] for c in adapted]
    X: list[np.ndarray] = []
    y: list[str] = []
    groups: list[str] = []
    for name, e in bank.entries.items():
        if e.action not in ACTIONS:
            continue
        m = e.model
        ends = np.cumsum(m.lengths_)
        for a, b in zip(ends - m.lengths_, ends):
            if b - a >= 3:
                X.append(np.asarray(m.train_audio_[a:b], dtype=float))
                y.append(e.action)
                groups.append(e.person or name)
    kept = _learnable(list(zip(X, y, groups)))
    return [c[0] for c in kept], [c[1] for c in kept], [c[2] for c in kept]


def _learnable(clips: list[tuple[np.ndarray, str, str]]) -> list[tuple[np.ndarray, str, str]]:
    """The clips of the actions with at least ``MIN_CLIPS`` clips; none unless two actions are left."""
    counts = {lab: sum(c[1] == lab for c in clips) for _, lab, _ in clips}
    kept = [c for c in clips if counts[c[1]] >= MIN_CLIPS]
    return kept if len({c[1] for c in kept}) >= 2 else []


def train_bank_classifier(bank: Any) -> ActionClassifier | None:
    """An action classifier on ``training_clips(bank)``; None when fewer than two actions have
    ``MIN_CLIPS`` clips (a per-person bank, a single model, a one-take corpus): the bank decides."""
    X, y, groups = training_clips(bank)
    if not X:
        return None
    clf = ActionClassifier(fps=bank.fps, sr=bank.sr, features=bank.features, max_false_reject=0.0)
    return clf.fit(X, y, groups)


def _key(bank: Any) -> str:
    h = hashlib.sha256(f"v{CLASSIFIER_VERSION} fe{FRONT_END_VERSION} cf{CLIP_FEATURES_VERSION} "
                       f"{bank.sr} {bank.fps}".encode())
    for name, e in bank.entries.items():
        h.update(f"{name}:{e.action}:{e.person}:{data_sha256(e.model)};".encode())
    if getattr(bank, "adaptation", None) is not None:
        ad = bank.adaptation
        h.update(f"{array_sha256(ad.frames)} {array_sha256(ad.lengths)} {','.join(ad.labels)}".encode())
    return h.hexdigest()[:16]


def default_classifier(bank: Any) -> ActionClassifier | None:
    """``train_bank_classifier(bank)``, cached under ``nsa.paths.cache_dir()``."""
    from nsa.paths import cache_dir

    path = cache_dir() / f"bank-classifier-{_key(bank)}.npz"
    if path.is_file():
        try:
            return ActionClassifier.load(path)
        except ModelFileError as e:
            log.warning("cached default classifier unusable (%s); retraining", e)
    clf = train_bank_classifier(bank)
    if clf is not None:
        clf.save(path)
    return clf
