"""The shipped default action classifier: trained on a synthetic voice world, no real data.

Without a speaker profile or ``--detector``, replay and live used to let the bank's likelihoods
pick the action. On real voices those rank voices, not actions: over the laugh/cry/sneeze/yawn
clips of ``../shared/data/nonverbal`` the per-action best log-likelihood of the default bank is
24 % right (chance; docs/results/real_voices.md). The action classifier's event statistics
(envelope, rhythm, cepstral summary; ``nsa.classify``) transfer better, so the default choice is
a classifier; the model within its action is still the bank's best-scoring one
(``nsa.live.choose.choose_model``).

What it is trained on, decoupled from the bank's corpus: the **voice world**
(``nsa.corpus.voice_world``), ``WORLD_SPEAKERS`` synthetic speakers (children, women, men, rough
and breathy voices) with one take of each of the bank's actions, timed from broad literature
ranges, of varied vowel quality, through the corpus's recording channel; plus the bank's own
training takes (its voices must not be strangers: on the corpus's unseen performers P09/P10 the
world alone took 2 of their 4 sneezes for cries). Trained on the bank's 8 performers' takes
alone, the classifier learnt their one way of timing each action and reached 44 % on the real
clips; with the world 50-58 % (docs/results/real_voices.md). Every clip is cut to its event as
the live detector would (``event_span``) before its statistics are taken, so training sees what
replay and live classify (every real clip there is one detector event, as a world yawn or cry
is). 120 speakers: 60 held-out speakers of world 4 are 87 % right, and the build stays near a
minute of CPU on 2 cores.

Four classes (the bank's actions) and no confidence floor (``max_false_reject=0``): generated
non-target sounds as ``other`` and the floor calibrated on synthetic folds made most real
target clips ``other`` (docs/results/real_voices.md). Open-set rejection is the profile's job
(``nsa enroll``). Learning `other` from the world's speakers talking and generated music,
knocks, room noise and babble (``train_bank_classifier(other=True)``) rejects 83 % of held-out
world speech at 1.7 % false rejection of held-out world targets, but 25 % of the real target
clips fall to it (56 -> 41 % right; docs/results/classifier_open_set.md, "Speech and the
shipped open set"), so it is not the default.

A separate speech gate before the four actions (``nsa.speech_gate``) is: ``default_classifier``
carries one at ``SPEECH_GATE_ALPHA`` 0.005, its non-speech the targets of worlds 4, 7 and 8
(``SPEECH_GATE_WORLDS``), so a person talking near the microphone animates nothing. Trained on
the shipped world alone (at 0.01) it took 7 of 13 real laughs, whose calls change vowel as the
shipped world's do not; with worlds 7 and 8's laughs, which vary from call to call, among its
non-speech it gates 80 % of held-out world speech, no held-out world-4 target and 0.4 % of the
targets of worlds 5, 6 and 9 (never trained on); on ../shared/data/nonverbal it left the real
targets at 56.25 % right (one laugh, called a sneeze without it, not animated), stopped 2 of 29
real coughs, and both real read sentences of ../shared/data/ema animate nothing
(docs/results/classifier_open_set.md, "Session 22: O"). ``train_bank_classifier`` itself adds a
gate only when asked (``speech_gate``).

Training-time augmentation (``train_bank_classifier(augment=...)``: crops and tempo changes,
spectral-rate and channel copies, the LDA shrunk as the originals ask) is an option, not the
default: on proxy shifts between synthesisers (``tools/cross_synth.py``) no augmented recipe
transferred better than the plain one, the worst shift (the corpus's performers -> world
speakers) losing 2-5 points (docs/results/cross_synth.md).

A bank adapted by ``nsa adapt`` carries the labelled clips it was adapted to
(``Bank.adaptation``); when they cover two actions or more the classifier is trained on those
real clips instead: on ../shared/data/nonverbal, trained on one speaker-disjoint fold, it is
81-92 % right on the other.

Cached under ``nsa.paths.cache_dir()``, built only when a no-profile choice first needs it: the
world's event frames (``cached_world_clips``: keyed by the world's version and size, the front
end's whole record, the rate, frame rate and action set, so every bank of one front end shares
them) and the classifier per bank (keyed by those, the clip-feature version and what it reads of
the models: each entry's name, action, person, training audio and take lengths, not the visual
side, so a blendshape bank trained on a marker bank's audio shares its file; an adapted bank's by
its clips).
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np

from nsa.background_gate import BACKGROUND_GATE_VERSION, BackgroundGate
from nsa.classify import CLIP_FEATURES_VERSION, ActionClassifier
from nsa.corpus.capture import NO_CAPTURE, Capture
from nsa.corpus.crops import NO_CROPS, Crops, take_cuts
from nsa.errors import ModelFileError
from nsa.features import MfccConfig, front_end_record
from nsa.io.arrayfile import array_sha256, load_arrays, save_arrays
from nsa.markers import ACTIONS
from nsa.nontarget_gate import NontargetGate
from nsa.speech_gate import PREFIX_GATE_VERSION, SPEECH_GATE_VERSION, SPEECH_PREFIX_S, PrefixGate, SpeechGate

log = logging.getLogger(__name__)

CLASSIFIER_VERSION = 2  # 1: trained on the bank's own takes alone
SPEECH = "speech"  # world_clips' name for a speaker talking (nsa.corpus.voice_world.world_speech)
# The generated families ``train_bank_classifier(other=True)``'s `other` learns besides speech:
# sounds no vocal target is like. Not cough, breath, snore or sigh: against the real targets they
# collide (the real recordings are nearer each other than any synthetic sound;
# docs/results/classifier_open_set.md, "Cough against sneeze").
OTHER_FAMILIES: tuple[str, ...] = ("babble", "music", "knock", "room")
OTHER_PER_FAMILY = 20
OTHER_SEED = 0
OTHER_VERSION = 1  # bump whenever nsa.corpus.other_sounds' clips of OTHER_FAMILIES would change
WORLD_FILE = "nsa-voice-world-features"
MIN_CLIPS = 3  # clips an action needs to be learnt (LDA needs more samples than classes)
WORLD_SPEAKERS = 120  # speakers of the voice world, one take of each action each (module docstring)
WORLD_SEED = 0
_DB = 10.0 / np.log(10.0)  # natural-log energy -> dB
# The live detector's thresholds (config/live.toml [detect]: on_db, off_db) on the front end's
# floor-relative energy: where an event starts and ends.
EVENT_ON_DB, EVENT_OFF_DB = 8.0, 4.0
# The live path decides on an event's first frames (config/live.toml [select]: first_s, its
# revisions every revise_s until settle_s, 1.0 s when this was measured, 6.0 s since):
# ``onset_prefixes`` cuts training events as the first second's decisions cut them
# (docs/results/live_real_voices.md: trained on them too, the classifier names held-out world
# speakers' prefixes better but real voices' no better, so the default does not use them).
PREFIX_S = (0.15, 0.4, 0.65, 0.9, 1.0)
# The default classifier's augmentation (``augmented``): none (docs/results/cross_synth.md; an
# option of ``train_bank_classifier``).
DEFAULT_AUGMENT: tuple[str, ...] = ()
AUGMENT_COPIES = 2
# The odds that a world training take's capture ran a phone's AGC, noise suppression or Opus
# (``nsa.corpus.capture``; ``train_bank_classifier(capture=...)``): none, as shipped, until the
# rule pre-registered in docs/results/real_voices.md "Session 23: Y" says otherwise.
DEFAULT_CAPTURE = NO_CAPTURE
# Cut copies of each world training take (``nsa.corpus.crops``: live-path prefixes, recording windows;
# ``train_bank_classifier(crops=...)``): none, as shipped, until the rule pre-registered in
# docs/results/real_voices.md "Session 23: Y, round 2" says otherwise.
DEFAULT_CROPS = NO_CROPS
# The default classifier's speech gate (``train_speech_gate``; nsa.speech_gate): its budget of
# targets gated and the world versions whose targets are its non-speech (None: the shipped world).
# Chosen by the rule pre-registered in docs/results/classifier_open_set.md "Session 22: O" (H2).
SPEECH_GATE_ALPHA = 0.005
SPEECH_GATE_WORLDS: tuple[int | None, ...] = (None, 7, 8)
# The live path's speech gate on onset prefixes (``default_prefix_gate``; nsa.speech_gate.PrefixGate;
# config/live.toml [select] speech_prefix_gate): its budget per prefix length and the nuclei a
# prefix needs (P1, chosen on held-out world speakers by the rule pre-registered in
# docs/results/classifier_open_set.md "Session 22: O, round 2"; the same non-speech as the
# whole-event gate). Off by default: live, it gated neither real read sentence.
SPEECH_PREFIX_ALPHA = 0.0025
SPEECH_PREFIX_MIN_NUCLEI = 1
# The cough-and-sigh gate (``train_nontarget_gate``; nsa.nontarget_gate): its budget of targets
# gated per kind, action and world, its features, the world speakers it trains and calibrates on
# (twice the classifier's: at 120 the limit, the largest out-of-fold score, let 2 of 60 held-out
# yawns through) and the world versions whose speakers and channels its coughs and sighs
# (nsa.corpus.nontarget) are drawn from. These are M1, chosen on fresh held-out speakers by the rule
# pre-registered in docs/results/classifier_open_set.md "Session 23: K" (no held-out world-4 target
# gated, 41 % of the held-out coughs and sighs). Opt-in, not in the default classifier: on the real
# clips it gated no cough or sigh (and one yawn the default calls a sneeze).
NONTARGET_GATE_ALPHA = 0.005
NONTARGET_GATE_FEATURES = "clip+speech"
NONTARGET_GATE_C = 0.1
NONTARGET_GATE_SPEAKERS = 240
NONTARGET_GATE_WORLDS: tuple[int, ...] = (4, 8)


def bank_actions(bank: Any) -> tuple[str, ...]:
    """The actions the bank has models of, in ``ACTIONS`` order."""
    have = {e.action for e in bank.entries.values()}
    return tuple(a for a in ACTIONS if a in have)


def event_span(A: np.ndarray, on_db: float = EVENT_ON_DB, off_db: float = EVENT_OFF_DB) -> np.ndarray:
    """The frames of ``A`` from the first one ``on_db`` above the floor to the last one
    ``off_db`` above it (what the live detector cuts from a clip holding one sound); the whole
    of ``A`` when nothing rises ``on_db`` above the floor."""
    e = A[:, 0] * _DB
    on = np.flatnonzero(e >= on_db)
    if len(on) == 0:
        return A
    off = np.flatnonzero(e >= off_db)
    return A[on[0]:max(off[-1] + 1, on[0] + 3)]


def onset_prefixes(X: list[np.ndarray], y: list[str], groups: list[str], fps: float,
                   seconds: tuple[float, ...] = PREFIX_S,
                   whole: bool = True) -> tuple[list[np.ndarray], list[str], list[str]]:
    """Each event of ``X`` (``whole``; else only those no longer than ``seconds``' last, which
    the live path sees whole) and, for each of ``seconds`` shorter than it, its first that many
    seconds (at least 3 frames, as ``nsa.live.pipeline`` cuts the event it classifies): the same
    clips as the live path sees them while it decides, so augmentation, not new data (a prefix
    keeps its event's label and group, so calibration folds stay speaker-disjoint)."""
    last = max(3, int(round(max(seconds) * fps)))
    keep = [i for i, A in enumerate(X) if whole or len(A) <= last]
    Xo, yo, go = [X[i] for i in keep], [y[i] for i in keep], [groups[i] for i in keep]
    for A, lab, g in zip(X, y, groups):
        for s in seconds:
            n = max(3, int(round(s * fps)))
            if n < len(A):
                Xo.append(A[:n])
                yo.append(lab)
                go.append(g)
    return Xo, yo, go



# Training-time augmentation (``augment``): copies of each training event as a source other than
# the voice world could deliver it, so the classifier leans less on what one synthesiser fixes
# (docs/results/cross_synth.md). Ranges: users trim clips and real events are shorter or longer
# than the literature's (``time``: crop to 40-100 % of the event, tempo x0.7-1.4 by resampling
# the frame sequence); a synthesiser's spectrum changes at its own rate (``spectral``: the cepstra
# smoothed over 3-5 frames, or jittered frame by frame by 0.3-0.8 of their mean frame-to-frame
# change; the energy column untouched); a microphone's or a room's colouring is a constant
# cepstral offset (``channel``: c1-c12 offset by N(0, 0.3) of each column's spread).
AUGMENTATIONS: tuple[str, ...] = ("time", "spectral", "channel")
CROP = (0.4, 1.0)
TEMPO = (0.7, 1.4)
SMOOTH_FRAMES = (3, 5)
JITTER = (0.3, 0.8)
CHANNEL_SD = 0.3


def crop_tempo(A: np.ndarray, rng: np.random.Generator, crop: tuple[float, float] = CROP,
               tempo: tuple[float, float] = TEMPO) -> np.ndarray:
    """A random ``crop`` fraction of event ``A`` (random start), its frame sequence resampled at a
    random ``tempo`` (> 1 faster, so fewer frames; linear interpolation per column), re-cut to
    its event (``event_span``), at least 3 frames."""
    T = len(A)
    n = min(T, max(3, int(round(rng.uniform(*crop) * T))))
    start = int(rng.integers(0, T - n + 1))
    B = A[start:start + n]
    m = max(3, int(round(n / rng.uniform(*tempo))))
    t = np.linspace(0.0, n - 1.0, m)
    B = np.stack([np.interp(t, np.arange(n), B[:, j]) for j in range(B.shape[1])], axis=1)
    C = event_span(B)
    return C if len(C) >= 3 else B


def spectral_rate(A: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``A`` with its cepstra (columns 1 on) changing more slowly (a moving average over
    ``SMOOTH_FRAMES`` frames) or faster (frame-wise Gaussian jitter of ``JITTER`` times each
    column's mean frame-to-frame change), even odds; the energy column untouched."""
    B = np.array(A, dtype=float)
    C = B[:, 1:]
    if rng.random() < 0.5:
        w = int(rng.choice(SMOOTH_FRAMES))
        P = np.pad(C, ((w // 2, w // 2), (0, 0)), mode="edge")
        B[:, 1:] = np.stack([np.convolve(P[:, j], np.ones(w) / w, mode="valid") for j in range(C.shape[1])], axis=1)
    else:
        step = np.abs(np.diff(C, axis=0)).mean(0) if len(C) > 1 else np.zeros(C.shape[1])
        B[:, 1:] = C + rng.normal(0.0, 1.0, C.shape) * rng.uniform(*JITTER) * step
    return B


def channel_offset(A: np.ndarray, rng: np.random.Generator, sd: float = CHANNEL_SD) -> np.ndarray:
    """``A`` with a constant random offset on its cepstra (columns 1 on): ``sd`` times each
    column's spread over the event, a fixed colouring of the spectrum."""
    B = np.array(A, dtype=float)
    B[:, 1:] += rng.normal(0.0, sd, B.shape[1] - 1) * (B[:, 1:].std(0) + 1e-9)
    return B


_AUGMENT_FN: dict[str, Callable[[np.ndarray, np.random.Generator], np.ndarray]] = {
    "time": crop_tempo, "spectral": spectral_rate, "channel": channel_offset}


def original_shrinkage(X: list[np.ndarray], y: list[str], fps: float) -> float:
    """The Ledoit-Wolf shrinkage of the LDA's class covariances (as scikit-learn's
    ``shrinkage="auto"`` estimates it per class on standardised features; here averaged over the
    classes) on the un-augmented events ``X``: augmented copies are not independent samples, and
    counted as such they shrink the covariance three times less (0.22 -> 0.07 on the world), which
    costs 10 points from the world to the corpus (docs/results/cross_synth.md)."""
    from sklearn.covariance import ledoit_wolf_shrinkage

    from nsa.classify_features import clip_features

    F = np.stack([clip_features(A, fps) for A in X])
    F = (F - F.mean(0)) / np.where(F.std(0) < 1e-9, 1.0, F.std(0))
    ya = np.asarray(y)
    per = []
    for c in sorted(set(y)):
        Fc = F[ya == c]
        if len(Fc) >= 2:
            sd = Fc.std(0)
            per.append(float(ledoit_wolf_shrinkage((Fc - Fc.mean(0)) / np.where(sd < 1e-9, 1.0, sd))))
    return float(np.mean(per)) if per else 0.0


def augmented(X: list[np.ndarray], y: list[str], groups: list[str], kinds: tuple[str, ...], copies: int = 2,
              seed: int = 0) -> tuple[list[np.ndarray], list[str], list[str]]:
    """``X`` and ``copies`` augmented copies of each event, each through every one of ``kinds``
    (``AUGMENTATIONS``, applied in that order) with its own draws; a copy keeps its event's
    label and group, so calibration folds stay speaker-disjoint. Seeded by ``seed`` alone."""
    bad = sorted(set(kinds) - set(AUGMENTATIONS))
    if bad:
        raise ValueError(f"unknown augmentations {bad}; expected some of {AUGMENTATIONS}")
    if not kinds or copies <= 0:
        return list(X), list(y), list(groups)
    rng = np.random.default_rng(seed)
    Xo, yo, go = list(X), list(y), list(groups)
    for _ in range(copies):
        for A, lab, g in zip(X, y, groups):
            B = np.asarray(A, dtype=float)
            for k in AUGMENTATIONS:
                if k in kinds:
                    B = _AUGMENT_FN[k](B, rng)
            Xo.append(B)
            yo.append(lab)
            go.append(g)
    return Xo, yo, go


def _speaker_clips(index: int, actions: tuple[str, ...], sr: int, fps: float, features: MfccConfig,
                   seed: int, version: int | None = None, capture: Capture = NO_CAPTURE) -> list[tuple[np.ndarray, str]]:
    """(event frames, action) of world speaker ``index``'s take of each action (``SPEECH``:
    the speaker talking) in world ``version`` (None: ``WORLD_VERSION``), the action takes
    captured with a phone's AGC and noise suppression at ``capture``'s odds (``world_take``)."""
    from nsa.corpus.voice_world import WORLD_VERSION, world_speech, world_take
    from nsa.hmm.takes import audio_features

    out = []
    for action in actions:
        audio, _ = (world_speech(index, 1, seed, sr) if action == SPEECH else
                    world_take(index, action, 1, seed, sr, version=version or WORLD_VERSION, capture=capture))
        A = event_span(audio_features(audio, sr, fps, features))
        if len(A) >= 3:
            out.append((A.astype(np.float32), action))
    return out


def world_clips(actions: tuple[str, ...], sr: int, fps: float, features: MfccConfig,
                speakers: int = WORLD_SPEAKERS, seed: int = WORLD_SEED,
                n_jobs: int = 2, first: int = 0, version: int | None = None,
                capture: Capture = NO_CAPTURE) -> tuple[list[np.ndarray], list[str], list[str]]:
    """(front-end frames, action, speaker) of the voice world's events: ``speakers`` speakers
    from index ``first`` on (the default classifier's are 0 up; held-out ones lie beyond) x one
    take of each of ``actions``, generated in ``n_jobs`` processes (``nsa.parallel``), of world
    ``version`` (None: the shipped ``WORLD_VERSION``; ``nsa.corpus.voice_world.WORLD_VERSIONS``),
    captured with a phone's AGC and noise suppression at ``capture``'s odds (``nsa.corpus.capture``)."""
    from nsa.parallel import run_tasks

    idx = range(first, first + speakers)
    calls = [(_speaker_clips, (i, tuple(actions), int(sr), float(fps), features, seed, version, capture)) for i in idx]
    per = run_tasks(calls, n_jobs, f"voice world: {speakers} speakers x {len(actions)} actions")
    X, y, groups = [], [], []
    for i, clips in zip(idx, per):
        for A, action in clips:
            X.append(np.asarray(A, dtype=float))
            y.append(action)
            groups.append(f"W{i + 1:03d}")
    return X, y, groups


def cached_world_clips(actions: tuple[str, ...], sr: int, fps: float, features: MfccConfig,
                       speakers: int = WORLD_SPEAKERS, n_jobs: int = 2, seed: int = WORLD_SEED,
                       first: int = 0, version: int | None = None,
                       capture: Capture = NO_CAPTURE) -> tuple[list[np.ndarray], list[str], list[str]]:
    """``world_clips``, cached under ``nsa.paths.cache_dir()`` (one file per world version
    (None: ``WORLD_VERSION``), seed, speakers, capture odds, front end, rate, frame rate and
    action set: every bank of one front end shares it). Several actions are put together from
    each action's own file (a speaker's take of one action does not depend on the others'), so
    banks of other action sets share the work: after a laugh-and-sneeze bank's build, the
    default bank's has only the cries and yawns to make."""
    from nsa.corpus.versions import SPEECH_VERSION, WORLD_VERSION

    tag = f"world v{version or WORLD_VERSION} n{speakers} s{seed} {sr} {fps} {','.join(actions)} "
    if first:  # the default world's tag (first 0) is unchanged, so its cache stays valid
        tag += f"from {first} "
    if SPEECH in actions:  # the action takes' cache stays valid when speech changes
        tag += f"speech v{SPEECH_VERSION}"
    if capture.tag():  # likewise without the capture's stages
        tag += f" {capture.tag()}"
    if len(actions) == 1:
        return _cached_clips("voice-world", tag, features, lambda: world_clips(actions, sr, fps, features, speakers,
                                                                                 seed, n_jobs, first, version, capture))
    return _cached_clips("voice-world", tag, features, lambda: _speaker_major(
        actions, [cached_world_clips((a,), sr, fps, features, speakers, n_jobs, seed, first, version, capture)
                  for a in actions]))


def _speaker_major(actions: tuple[str, ...], parts: list[tuple[list[np.ndarray], list[str], list[str]]]
                   ) -> tuple[list[np.ndarray], list[str], list[str]]:
    """``world_clips(actions)``'s order (speaker by speaker, each speaker's takes in ``actions``
    order) from ``parts``, each action's own ``world_clips`` in speaker order."""
    speakers = list(dict.fromkeys(g for _, _, groups in parts for g in groups))
    speakers.sort(key=lambda g: int(g[1:]))  # W001, W002, ...: a speaker missing from one part keeps its place
    by = [dict(zip(groups, X)) for X, _, groups in parts]
    X, y, out = [], [], []
    for g in speakers:
        for action, clips in zip(actions, by):
            if g in clips:
                X.append(clips[g])
                y.append(action)
                out.append(g)
    return X, y, out


def _speaker_crops(index: int, actions: tuple[str, ...], sr: int, fps: float, features: MfccConfig,
                   seed: int, version: int | None, capture: Capture, crops: Crops) -> list[tuple[np.ndarray, str]]:
    """(event frames, action) of ``crops``' audio cuts (``nsa.corpus.crops.take_cuts``) of world speaker
    ``index``'s take of each action, each cut clip through the front end and ``event_span`` as a whole take."""
    from nsa.corpus.voice_world import WORLD_VERSION, world_take
    from nsa.hmm.takes import audio_features

    out = []
    for action in actions:
        audio, info = world_take(index, action, 1, seed, sr, version=version or WORLD_VERSION, capture=capture)
        on, off = info["lead_s"], info["duration_s"] - info["trail_s"]
        for _, r0, r1 in take_cuts(crops, seed, index, ACTIONS.index(action), on, off, len(audio) / sr):
            A = event_span(audio_features(audio[int(r0 * sr):int(r1 * sr)], sr, fps, features))
            if len(A) >= 3:
                out.append((A.astype(np.float32), action))
    return out


def cached_world_crops(actions: tuple[str, ...], sr: int, fps: float, features: MfccConfig, crops: Crops,
                       speakers: int = WORLD_SPEAKERS, n_jobs: int = 2, seed: int = WORLD_SEED, first: int = 0,
                       version: int | None = None,
                       capture: Capture = NO_CAPTURE) -> tuple[list[np.ndarray], list[str], list[str]]:
    """(event frames, action, speaker) of ``crops``' cuts of the takes ``cached_world_clips`` holds whole
    (the same speakers, seed, version and capture), cached as it is; empty without crops."""
    from nsa.corpus.versions import WORLD_VERSION

    if not crops.tag():
        return [], [], []

    def build() -> tuple[list[np.ndarray], list[str], list[str]]:
        from nsa.parallel import run_tasks

        idx = range(first, first + speakers)
        calls = [(_speaker_crops, (i, tuple(actions), int(sr), float(fps), features, seed, version, capture, crops))
                 for i in idx]
        per = run_tasks(calls, n_jobs, f"voice world crops: {speakers} speakers x {len(actions)} actions")
        rows = [(np.asarray(A, dtype=float), a, f"W{i + 1:03d}") for i, clips in zip(idx, per) for A, a in clips]
        return [r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows]

    tag = f"world v{version or WORLD_VERSION} n{speakers} s{seed} from {first} {sr} {fps} {','.join(actions)} "
    tag += f"{crops.tag()} {capture.tag()}"
    return _cached_clips("voice-world-crops", tag, features, build)


def _generated_clip(family: str, seed: int, index: int, sr: int, fps: float, features: MfccConfig) -> np.ndarray:
    """The event frames of generated clip ``index`` of ``family`` (``nsa.corpus.other_sounds``)."""
    from nsa.corpus.other_sounds import generate
    from nsa.hmm.takes import audio_features

    return event_span(audio_features(generate(family, seed, index, sr), sr, fps, features)).astype(np.float32)


def cached_generated_clips(sr: int, fps: float, features: MfccConfig, families: tuple[str, ...] = OTHER_FAMILIES,
                           per_family: int = OTHER_PER_FAMILY, seed: int = OTHER_SEED,
                           n_jobs: int = 2) -> tuple[list[np.ndarray], list[str], list[str]]:
    """(event frames, family, group) of ``per_family`` generated clips of each of ``families``,
    cached as ``cached_world_clips`` is; ten pseudo-speakers (``G0``-``G9``) per family, so
    speaker-disjoint inner folds hold clips of every family out."""
    from nsa.corpus.other_sounds import FAMILIES

    def build() -> tuple[list[np.ndarray], list[str], list[str]]:
        from nsa.parallel import run_tasks

        keys = [(fam, i) for fam in families for i in range(per_family)]
        calls = [(_generated_clip, (fam, seed, i, int(sr), float(fps), features)) for fam, i in keys]
        X = run_tasks(calls, n_jobs, f"generated other: {len(families)} families x {per_family}")
        kept = [(np.asarray(A, dtype=float), fam, f"G{i % 10}") for A, (fam, i) in zip(X, keys) if len(A) >= 3]
        return [k[0] for k in kept], [k[1] for k in kept], [k[2] for k in kept]

    tag = f"other v{OTHER_VERSION} {','.join(families)} of {','.join(FAMILIES)} x{per_family} s{seed} {sr} {fps} "
    return _cached_clips("generated-other", tag, features, build)


def clips_path(name: str, tag: str, features: MfccConfig) -> Path:
    """Where ``_cached_clips`` keeps ``name``'s frames: keyed by ``tag`` and the front end's record,
    so clips featurised by another front end are never served."""
    from nsa.paths import cache_dir

    h = hashlib.sha256(tag.encode())
    h.update(json.dumps(front_end_record(features), sort_keys=True).encode())
    return cache_dir() / f"{name}-{h.hexdigest()[:16]}.npz"


# What each clip cache ``_cached_clips`` builds is for: its one "building ..." line names it (a first
# replay with the background gate on builds the gate's clips after the classifier's; both said
# "for the default classifier").
CLIPS_FOR = {"voice-world": "the default classifier and its gates", "voice-world-crops": "the default classifier",
             "generated-other": "the default classifier's 'other'", "nontarget": "the cough-and-sigh gate",
             "backgrounds": "the background gate", "background-mixed-targets": "the background gate"}


def _cached_clips(name: str, tag: str, features: MfccConfig,
                  build: Callable[[], tuple[list[np.ndarray], list[str], list[str]]]) -> tuple[list[np.ndarray], list[str], list[str]]:
    """``build()``'s (frames, labels, groups), cached under ``nsa.paths.cache_dir()`` as
    ``name``-<hash of ``tag`` and the front end's record>."""
    from nsa.paths import build_lock

    from nsa.paths import load_cached

    def load(file: Path) -> tuple[list[np.ndarray], list[str], list[str]]:
        meta, arr = load_arrays(file, WORLD_FILE, 1, required=("frames", "lengths"), what=name)
        try:
            ends = np.cumsum(arr["lengths"])
            X = [arr["frames"][a:b].astype(float) for a, b in zip(ends - arr["lengths"], ends)]
            return X, list(meta["labels"]), list(meta["groups"])
        except (KeyError, ValueError) as e:
            raise ModelFileError(f"malformed clips record: {e}", path=file) from e

    path = clips_path(name, tag, features)
    with build_lock(path):
        cached, path = load_cached(path, load, name)  # a newer nsa's file: kept, this nsa's own beside it
        if cached is not None:
            return cached
        log.info("building %s (%s) for %s, once", name, tag.strip(), CLIPS_FOR.get(name, "nsa's defaults"))
        X, y, groups = build()
        save_arrays(path, WORLD_FILE, 1, {"frames": np.concatenate(X).astype(np.float32),
                                          "lengths": np.array([len(a) for a in X])},
                    {"labels": y, "groups": groups})
    return X, y, groups


def bank_takes(bank: Any) -> tuple[list[np.ndarray], list[str], list[str]]:
    """(event frames, action, performer) of every training take of the bank's action models."""
    X: list[np.ndarray] = []
    y: list[str] = []
    groups: list[str] = []
    for name, e in bank.entries.items():
        if e.action not in ACTIONS:
            continue
        m = e.model
        ends = np.cumsum(m.lengths_)
        for a, b in zip(ends - m.lengths_, ends):
            A = event_span(np.asarray(m.train_audio_[a:b], dtype=float))
            if len(A) >= 3:
                X.append(A)
                y.append(e.action)
                groups.append(e.person or name)
    return X, y, groups


def adaptation_clips(bank: Any) -> tuple[list[np.ndarray], list[str], list[str]]:
    """(frames, action, group) of the labelled clips ``nsa adapt`` stored in the bank, one group
    per clip, when at least two actions have ``MIN_CLIPS`` of them; else empty lists."""
    adapted = bank.adaptation.clips() if getattr(bank, "adaptation", None) is not None else []
    clips = [(A, lab, f"adapt:{i}") for i, (A, lab) in enumerate(adapted)]
    counts = {lab: sum(c[1] == lab for c in clips) for _, lab, _ in clips}
    kept = [c for c in clips if counts[c[1]] >= MIN_CLIPS]
    if len({c[1] for c in kept}) < 2:
        return [], [], []
    return [c[0] for c in kept], [c[1] for c in kept], [c[2] for c in kept]


def training_clips(bank: Any, speakers: int = WORLD_SPEAKERS, n_jobs: int = 2, seed: int = WORLD_SEED,
                   version: int | None = None, capture: Capture = NO_CAPTURE,
                   crops: Crops = NO_CROPS) -> tuple[list[np.ndarray], list[str], list[str]]:
    """(front-end frames, action, group) to train on: the bank's adaptation clips when it has
    them (the user's voice), else the voice world's (of ``seed`` and ``version``, None: the
    shipped one; captured at ``capture``'s odds) events of the bank's actions, ``crops``' cuts of
    them (``cached_world_crops``), plus the bank's own training takes (none when the bank has
    models of fewer than two actions)."""
    X, y, groups = adaptation_clips(bank)
    if X:
        return X, y, groups
    actions = bank_actions(bank)
    if len(actions) < 2:
        return [], [], []
    Xw, yw, gw = cached_world_clips(actions, bank.sr, bank.fps, bank.features, speakers, n_jobs, seed, version=version,
                                    capture=capture)
    Xc, yc, gc = cached_world_crops(actions, bank.sr, bank.fps, bank.features, crops, speakers, n_jobs, seed,
                                    version=version, capture=capture)
    Xb, yb, gb = bank_takes(bank)
    return Xw + Xc + Xb, yw + yc + yb, gw + gc + gb


def other_clips(bank: Any, speakers: int = WORLD_SPEAKERS,
                n_jobs: int = 2) -> tuple[list[np.ndarray], list[str], list[str]]:
    """(event frames, source, group) of ``train_bank_classifier(other=True)``'s ``other``: the world's
    speakers talking (source ``speech``; the same speakers as its action takes, so a voice is
    no cue) and the generated ``OTHER_FAMILIES`` (``cached_generated_clips``)."""
    Xs, _, gs = cached_world_clips((SPEECH,), bank.sr, bank.fps, bank.features, speakers, n_jobs)
    Xg, fg, gg = cached_generated_clips(bank.sr, bank.fps, bank.features, n_jobs=n_jobs)
    return Xs + Xg, [SPEECH] * len(Xs) + fg, gs + gg


def train_bank_classifier(bank: Any, speakers: int = WORLD_SPEAKERS, n_jobs: int = 2, other: bool = False,
                          max_false_reject: float = 0.0, augment: tuple[str, ...] = DEFAULT_AUGMENT,
                          copies: int = AUGMENT_COPIES, seed: int = WORLD_SEED,
                          version: int | None = None, calibration: str = "per_check",
                          speech_gate: float | None = None, capture: Capture | None = None,
                          crops: Crops | None = None) -> ActionClassifier | None:
    """An action classifier on ``training_clips(bank)``; None when there is nothing to tell
    apart (a per-person bank, a bank of one action): the bank decides. ``other``: with
    ``other_clips(bank)`` as a fifth class when the clips are the voice world's (not the
    default: module docstring); ``max_false_reject``: the open-set floor's and distance check's
    budget on inner folds (0: argmax); ``augment``: with ``copies`` augmented copies of each
    world and bank event (``augmented``; not of a user's adaptation clips), the LDA shrunk as
    the originals alone ask (``original_shrinkage``); ``seed``, ``version``: the world's (None:
    the shipped ``WORLD_VERSION``); ``calibration``: the open set's (``ActionClassifier``);
    ``speech_gate``: with a speech gate at that alpha (``train_speech_gate``; None: none;
    ``default_classifier`` asks for ``SPEECH_GATE_ALPHA``) when the clips are the voice world's;
    ``capture``: the world takes' odds of a phone's AGC and noise suppression (None:
    ``DEFAULT_CAPTURE``; the speech gate's clips keep none); ``crops``: cut copies of the world takes
    (``nsa.corpus.crops``; None: ``DEFAULT_CROPS``; the speech gate's clips keep none)."""
    X, y, groups = training_clips(bank, speakers, n_jobs, seed, version, DEFAULT_CAPTURE if capture is None else capture,
                                  DEFAULT_CROPS if crops is None else crops)
    if not X:
        return None
    adapted = bool(adaptation_clips(bank)[0])
    shrinkage: float | str = "auto"
    if augment and not adapted:
        shrinkage = original_shrinkage(X, y, bank.fps)
        X, y, groups = augmented(X, y, groups, tuple(augment), copies, seed)
    sources: list[str | None] = [None] * len(X)
    if other and not adapted:
        Xo, so, go = other_clips(bank, speakers, n_jobs)
        X, y, groups, sources = X + Xo, y + ["other"] * len(Xo), groups + go, sources + list(so)
    clf = ActionClassifier(fps=bank.fps, sr=bank.sr, features=bank.features, max_false_reject=max_false_reject,
                           shrinkage=shrinkage, calibration=calibration)
    clf.fit(X, y, groups, sources)
    return clf.with_speech_gate(train_speech_gate(bank, speakers, n_jobs, speech_gate)
                                if speech_gate is not None and not adapted else None)


def train_speech_gate(bank: Any, speakers: int = WORLD_SPEAKERS, n_jobs: int = 2,
                      alpha: float = SPEECH_GATE_ALPHA,
                      worlds: tuple[int | None, ...] = SPEECH_GATE_WORLDS) -> SpeechGate:
    """A ``SpeechGate`` on the voice world's speakers talking (``speakers`` of them) against the
    same speakers' takes of the bank's actions in each world version of ``worlds`` (None: the
    shipped one) and the bank's own training takes, its threshold conformal at ``alpha`` on
    speaker-disjoint out-of-fold target scores (``nsa.speech_gate``; the module docstring). Worlds 5-9's laughs change vowel and pitch from call to call as real laughs do
    (the shipped world's repeat one vowel), so with them the gate learns that a varied laugh is not speech."""
    return SpeechGate(bank.fps, alpha).fit(*speech_gate_clips(bank, speakers, n_jobs, worlds))


def speech_gate_clips(bank: Any, speakers: int = WORLD_SPEAKERS, n_jobs: int = 2,
                      worlds: tuple[int | None, ...] = SPEECH_GATE_WORLDS
                      ) -> tuple[list[np.ndarray], list[bool], list[str]]:
    """(event frames, is speech, speaker) the speech gates learn from (``train_speech_gate``)."""
    acts = bank_actions(bank)
    Xw: list[np.ndarray] = []
    gw: list[str] = []
    for version in dict.fromkeys(worlds):
        X, _, g = cached_world_clips(acts, bank.sr, bank.fps, bank.features, speakers, n_jobs, version=version)
        Xw, gw = Xw + X, gw + g
    Xb, _, gb = bank_takes(bank)
    Xs, _, gs = cached_world_clips((SPEECH,), bank.sr, bank.fps, bank.features, speakers, n_jobs)
    return Xw + Xb + Xs, [False] * (len(Xw) + len(Xb)) + [True] * len(Xs), gw + gb + gs


def _nontarget_speaker_clips(index: int, kinds: tuple[str, ...], sr: int, fps: float, features: MfccConfig,
                             seed: int, version: int) -> list[tuple[np.ndarray, str]]:
    """(event frames, kind) of world speaker ``index``'s cough and sigh (``nsa.corpus.nontarget``)."""
    from nsa.corpus.nontarget import nontarget_take
    from nsa.hmm.takes import audio_features

    out = []
    for kind in kinds:
        A = event_span(audio_features(nontarget_take(index, kind, 1, seed, sr, version=version)[0], sr, fps, features))
        if len(A) >= 3:
            out.append((A.astype(np.float32), kind))
    return out


def cached_nontarget_clips(sr: int, fps: float, features: MfccConfig, speakers: int = WORLD_SPEAKERS,
                           n_jobs: int = 2, seed: int = WORLD_SEED, first: int = 0,
                           version: int = 4) -> tuple[list[np.ndarray], list[str], list[str]]:
    """(event frames, kind, speaker) of the coughs and sighs (``nsa.corpus.nontarget.NONTARGETS``)
    of world speakers ``first`` .. ``first + speakers - 1`` as world ``version`` draws its
    speakers and channel, cached as ``cached_world_clips`` is."""
    from nsa.corpus.nontarget import NONTARGET_VERSION, NONTARGETS

    def build() -> tuple[list[np.ndarray], list[str], list[str]]:
        from nsa.parallel import run_tasks

        idx = range(first, first + speakers)
        calls = [(_nontarget_speaker_clips, (i, NONTARGETS, int(sr), float(fps), features, seed, version)) for i in idx]
        per = run_tasks(calls, n_jobs, f"coughs and sighs: {speakers} speakers")
        rows = [(np.asarray(A, dtype=float), kind, f"W{i + 1:03d}") for i, clips in zip(idx, per) for A, kind in clips]
        return [r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows]

    tag = f"nontarget v{NONTARGET_VERSION} world v{version} n{speakers} s{seed} from {first} {sr} {fps} "
    return _cached_clips("nontarget", tag, features, build)


def nontarget_gate_clips(bank: Any, speakers: int = WORLD_SPEAKERS, n_jobs: int = 2,
                         worlds: tuple[int | None, ...] = SPEECH_GATE_WORLDS,
                         nontarget_worlds: tuple[int, ...] = NONTARGET_GATE_WORLDS
                         ) -> tuple[list[np.ndarray], list[str], list[str], list[str]]:
    """(event frames, action or kind, speaker, source) the cough-and-sigh gate learns from
    (``train_nontarget_gate``): the targets of ``worlds`` and the bank's takes, and the same
    speakers' coughs and sighs as each of ``nontarget_worlds`` draws speakers and channels. The
    source is the world version (``world4`` for None); the bank's takes count as the first
    world's, the default classifier's other training data (too few for a limit of their own)."""
    from nsa.corpus.versions import WORLD_VERSION

    acts = bank_actions(bank)
    names = [f"world{v or WORLD_VERSION}" for v in dict.fromkeys(worlds)]
    parts = [cached_world_clips(acts, bank.sr, bank.fps, bank.features, speakers, n_jobs, version=v)
             for v in dict.fromkeys(worlds)] + [bank_takes(bank)]
    parts += [cached_nontarget_clips(bank.sr, bank.fps, bank.features, speakers, n_jobs, version=v)
              for v in dict.fromkeys(nontarget_worlds)]
    names += [names[0]] + [f"nontarget{v}" for v in dict.fromkeys(nontarget_worlds)]
    return ([A for p in parts for A in p[0]], [a for p in parts for a in p[1]], [g for p in parts for g in p[2]],
            [n for p, n in zip(parts, names) for _ in p[0]])


def train_nontarget_gate(bank: Any, speakers: int = NONTARGET_GATE_SPEAKERS, n_jobs: int = 2,
                         alpha: float = NONTARGET_GATE_ALPHA, feature_set: str = NONTARGET_GATE_FEATURES,
                         c: float = NONTARGET_GATE_C, worlds: tuple[int | None, ...] = SPEECH_GATE_WORLDS,
                         nontarget_worlds: tuple[int, ...] = NONTARGET_GATE_WORLDS,
                         by_source: bool = True) -> NontargetGate:
    """A ``NontargetGate`` on ``nontarget_gate_clips(bank)``: per kind, per action conformal at
    ``alpha`` (``by_source``: the largest of each world's limit for the action; else one limit
    over the worlds pooled, session 23 round 1's), the regressions' inverse L2 strength ``c``
    (``nsa.nontarget_gate``)."""
    X, labels, groups, sources = nontarget_gate_clips(bank, speakers, n_jobs, worlds, nontarget_worlds)
    return NontargetGate(bank.fps, alpha, feature_set, c).fit(X, labels, groups, sources if by_source else None)


def train_prefix_gate(bank: Any, speakers: int = WORLD_SPEAKERS, n_jobs: int = 2,
                      alpha: float = SPEECH_PREFIX_ALPHA, min_nuclei: int = SPEECH_PREFIX_MIN_NUCLEI,
                      prefixes_s: tuple[float, ...] = SPEECH_PREFIX_S,
                      worlds: tuple[int | None, ...] = SPEECH_GATE_WORLDS) -> PrefixGate:
    """A ``PrefixGate`` (the live path's speech gate on onset prefixes) on the clips
    ``train_speech_gate`` learns from, conformal at ``alpha`` per prefix length."""
    return PrefixGate(bank.fps, alpha, prefixes_s, min_nuclei).fit(*speech_gate_clips(bank, speakers, n_jobs, worlds))


def prefix_gate_path(bank: Any, speakers: int = WORLD_SPEAKERS) -> Path:
    """Where ``default_prefix_gate`` caches the prefix gate of ``bank``: its key is the default
    classifier's and the prefix gate's own version, budget, nuclei and prefix lengths."""
    from nsa.paths import cache_dir

    tag = f"{_key(bank, speakers)} p{PREFIX_GATE_VERSION} a{SPEECH_PREFIX_ALPHA} n{SPEECH_PREFIX_MIN_NUCLEI}"
    tag += f" {SPEECH_PREFIX_S}"
    return cache_dir() / f"speech-prefix-gate-{hashlib.sha256(tag.encode()).hexdigest()[:16]}.npz"


def default_prefix_gate(bank: Any, speakers: int = WORLD_SPEAKERS, n_jobs: int = 2) -> PrefixGate | None:
    """``train_prefix_gate(bank)``, cached beside ``default_classifier``'s file; None where the
    default classifier has no speech gate (an adapted bank, a bank of fewer than two actions)."""
    if adaptation_clips(bank)[0] or len(bank_actions(bank)) < 2:
        return None
    return _cached(prefix_gate_path(bank, speakers), PrefixGate.load, lambda: train_prefix_gate(bank, speakers, n_jobs),
                   "speech prefix gate", f"training the live speech prefix gate on the voice world ({speakers} speakers)")


class _SavesItself(Protocol):
    def save(self, path: str | Path) -> Path: ...


_Saved = TypeVar("_Saved", bound=_SavesItself)  # a model file kind with save(path) and a load(path)


def _cached(path: Path, load: Callable[[Path], _Saved], train: Callable[[], _Saved | None], what: str,
            training: str) -> _Saved | None:
    """``load(path)``; a missing or unusable file (a ModelFileError: an older version, a damaged
    file; a newer nsa's is kept and this nsa's own copy used beside it, ``nsa.paths.load_cached``) is trained anew (``training`` logged first, as the wait is long) and saved there. Under
    ``nsa.paths.build_lock``: a second process wanting it at the same time waits and loads it."""
    from nsa.paths import build_lock

    from nsa.paths import load_cached

    with build_lock(path):
        cached, file = load_cached(path, load, what)  # a newer nsa's file: kept, this nsa's own beside it
        if cached is not None:
            return cached
        log.info("%s", training)
        made = train()
        if made is not None:
            made.save(file)
    return made


def _key(bank: Any, speakers: int) -> str:
    from nsa.corpus.versions import WORLD_VERSION

    h = hashlib.sha256(f"v{CLASSIFIER_VERSION} cf{CLIP_FEATURES_VERSION} {bank.sr} {bank.fps} ".encode())
    h.update(json.dumps(front_end_record(bank.features), sort_keys=True).encode())
    X, y, _ = adaptation_clips(bank)
    if X:
        ad = bank.adaptation
        h.update(f"adapted {array_sha256(ad.frames)} {array_sha256(ad.lengths)} {','.join(ad.labels)}".encode())
    else:
        h.update(f"world v{WORLD_VERSION} n{speakers} s{WORLD_SEED} {','.join(bank_actions(bank))}".encode())
        if DEFAULT_AUGMENT:  # without augmentation the key is what it was, so caches stay valid
            h.update(f" augment {','.join(DEFAULT_AUGMENT)} x{AUGMENT_COPIES}".encode())
        if DEFAULT_CAPTURE.tag():  # likewise without the capture's stages
            h.update(f" {DEFAULT_CAPTURE.tag()}".encode())
        if DEFAULT_CROPS.tag():  # likewise without crops
            h.update(f" {DEFAULT_CROPS.tag()}".encode())
        h.update(f" gate v{SPEECH_GATE_VERSION} a{SPEECH_GATE_ALPHA} w{SPEECH_GATE_WORLDS}".encode())
        # what bank_takes reads, no more: the visual side never reaches the classifier, so a blendshape
        # bank trained on the markers bank's audio keys to the markers bank's classifier (default-tracks)
        for name, e in bank.entries.items():
            m = e.model
            h.update(f"{name}:{e.action}:{e.person}:{_audio_sha256(m.train_audio_)}:"
                     f"{array_sha256(np.asarray(m.lengths_))};".encode())
    return h.hexdigest()[:16]


# Decimals of the training audio the key hashes: the same WAV's features differ in the last bit with
# BLAS's thread count (1.8e-15 in one energy value of the default bank, built under 1 thread and under
# 2); features are cepstra and energies of magnitude 1-100: a difference below 1e-6 is noise, not other audio.
AUDIO_KEY_DECIMALS = 6


def _audio_sha256(A: np.ndarray) -> str:
    """``array_sha256`` of ``A`` rounded to ``AUDIO_KEY_DECIMALS`` (-0.0 as 0.0)."""
    return array_sha256(np.round(np.asarray(A, dtype=np.float64), AUDIO_KEY_DECIMALS) + 0.0)


def classifier_path(bank: Any, speakers: int = WORLD_SPEAKERS) -> Path:
    """Where ``default_classifier`` caches the classifier of ``bank``: one file for every bank of the
    same training audio (``_key``; the default markers and tracks banks of one recipe)."""
    from nsa.paths import cache_dir

    return cache_dir() / f"bank-classifier-{_key(bank, speakers)}.npz"


def default_classifier(bank: Any, speakers: int = WORLD_SPEAKERS, n_jobs: int = 2) -> ActionClassifier | None:
    """``train_bank_classifier(bank, speech_gate=SPEECH_GATE_ALPHA)``, cached at
    ``classifier_path(bank)`` (module docstring; an adapted bank's has no gate)."""
    if not adaptation_clips(bank)[0] and len(bank_actions(bank)) < 2:
        return None
    # the first replay/live after `make demo` waits here: say how long, and that it is only once
    return _cached(classifier_path(bank, speakers), ActionClassifier.load,
                   lambda: train_bank_classifier(bank, speakers, n_jobs, speech_gate=SPEECH_GATE_ALPHA),
                   "default classifier", f"training the default action classifier on the voice world ({speakers} "
                   "speakers): once per bank, then cached; a few minutes on 2 cores for the shipped world "
                   "(2-6 min seen on fresh machines, the longer ones under load)")


# The background gate (``train_background_gate``; nsa.background_gate; config/live.toml [select]
# background_gate, opt-in): its budget of targets gated per action, the generated backgrounds it
# learns from (nsa.corpus.backgrounds: BACKGROUND_CLIPS per kind, each cut BACKGROUND_CROPS + 2
# ways), the world targets mixed with one (BACKGROUND_MIX_SPEAKERS speakers x every action, at 5-35
# dB SNR, the corpus channel's range) and one onset prefix per target, its length drawn from
# BACKGROUND_PREFIX_S (the live path asks growing events: first_s, then every
# revise_s). Sizes (session 33): the first build in ~20 s, not minutes (docs/results/real_voices.md
# "Session 33: L": session 32's 300 backgrounds, 240 mixed targets and five prefixes of every one of
# ~1900 targets cost 252 s cold, most of it clip generation and ~9000 prefixes' features).
BACKGROUND_GATE_ALPHA = 0.005
BACKGROUND_CLIPS = 24
BACKGROUND_CROPS = 1
BACKGROUND_SEED = 0
BACKGROUND_MIX_SPEAKERS = 8
BACKGROUND_MIX_SNR_DB = (5.0, 35.0)
BACKGROUND_PREFIX_S = (0.65, 0.9, 1.4, 2.4, 3.9)
BACKGROUND_CROP_S = (0.5, 6.0)


def _background_clip(kind: str, index: int, sr: int, fps: float, features: MfccConfig) -> list[np.ndarray]:
    """Event frames of generated background ``index`` of ``kind`` as a detector could cut them:
    ``event_span`` of the clip, the clip from 0.1 s to its end (a sound starting: the quiet
    start's rise), and ``BACKGROUND_CROPS`` random crops of ``BACKGROUND_CROP_S`` (features are
    cheap beside a clip's generation)."""
    from nsa.corpus.backgrounds import background
    from nsa.hmm.takes import audio_features

    A = audio_features(background(kind, BACKGROUND_SEED, index, sr), sr, fps, features)
    rng = np.random.default_rng([BACKGROUND_SEED, index, len(kind), 0xC20])
    crops = []
    for _ in range(BACKGROUND_CROPS):
        n = int(rng.uniform(*BACKGROUND_CROP_S) * fps)
        at = int(rng.integers(0, max(1, len(A) - n)))
        crops.append(A[at:at + n])
    return [X.astype(np.float32) for X in (event_span(A), A[int(0.1 * fps):], *crops) if len(X) >= 3]


def _mixed_target_clips(index: int, actions: tuple[str, ...], sr: int, fps: float, features: MfccConfig,
                        version: int) -> list[tuple[np.ndarray, str]]:
    """(event frames, action) of world speaker ``index``'s take of each action with a generated
    background of the take's length (``nsa.corpus.backgrounds``, seed ``BACKGROUND_SEED + 1``: none
    the gate's negatives) mixed in at ``BACKGROUND_MIX_SNR_DB`` under the take's active level."""
    from nsa.corpus.backgrounds import KINDS, background
    from nsa.corpus.channel import active_level
    from nsa.corpus.voice_world import world_take
    from nsa.hmm.takes import audio_features

    out = []
    for ai, action in enumerate(actions):
        rng = np.random.default_rng([index, ai, version, 0x313])
        x = np.asarray(world_take(index, action, 1, WORLD_SEED, sr, version=version)[0], dtype=np.float64)
        s = len(x) / sr
        v = np.resize(background(str(rng.choice(KINDS)), BACKGROUND_SEED + 1, index * 8 + ai, sr, (s, s)), len(x))
        v = v / (np.sqrt(np.mean(v ** 2)) or 1.0) * active_level(x, sr) * 10 ** (-rng.uniform(*BACKGROUND_MIX_SNR_DB) / 20)
        y = np.clip(np.round((x + v) * 32767.0), -32768, 32767) / 32767.0
        A = event_span(audio_features(y, sr, fps, features))
        if len(A) >= 3:
            out.append((A.astype(np.float32), action))
    return out


def cached_background_clips(sr: int, fps: float, features: MfccConfig, per_kind: int = BACKGROUND_CLIPS,
                            n_jobs: int = 2) -> tuple[list[np.ndarray], list[str], list[str]]:
    """(event frames, kind, group) of ``per_kind`` generated backgrounds of each kind
    (``_background_clip``), ten pseudo-groups ``B0``-``B9``, cached as ``cached_world_clips`` is."""
    from nsa.corpus.backgrounds import BACKGROUND_KEY, GEN_SR, KINDS, SECONDS

    def build() -> tuple[list[np.ndarray], list[str], list[str]]:
        from nsa.parallel import run_tasks

        keys = [(kind, i) for kind in KINDS for i in range(per_kind)]
        per = run_tasks([(_background_clip, (kind, i, int(sr), float(fps), features)) for kind, i in keys], n_jobs,
                        f"generated backgrounds: {len(KINDS)} kinds x {per_kind}")
        rows = [(np.asarray(A, dtype=float), kind, f"B{i % 10}") for (kind, i), Xs in zip(keys, per) for A in Xs]
        return [r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows]

    tag = (f"backgrounds k{BACKGROUND_KEY} {','.join(KINDS)} x{per_kind} s{BACKGROUND_SEED} {sr} {fps} "
           f"{BACKGROUND_CROP_S} c{BACKGROUND_CROPS} g{GEN_SR} {SECONDS}")
    return _cached_clips("backgrounds", tag, features, build)


def cached_mixed_targets(actions: tuple[str, ...], sr: int, fps: float, features: MfccConfig,
                         speakers: int = BACKGROUND_MIX_SPEAKERS, n_jobs: int = 2,
                         versions: tuple[int, ...] = (4, 7, 8)) -> tuple[list[np.ndarray], list[str], list[str]]:
    """(event frames, action, speaker) of ``_mixed_target_clips`` for world speakers 0 ..
    ``speakers`` - 1, each in one world version of ``versions`` (in turn), cached."""
    from nsa.corpus.backgrounds import BACKGROUND_KEY, GEN_SR

    def build() -> tuple[list[np.ndarray], list[str], list[str]]:
        from nsa.parallel import run_tasks

        calls = [(_mixed_target_clips, (i, tuple(actions), int(sr), float(fps), features, versions[i % len(versions)]))
                 for i in range(speakers)]
        per = run_tasks(calls, n_jobs, f"world targets in a background: {speakers} speakers")
        rows = [(np.asarray(A, dtype=float), a, f"W{i + 1:03d}") for i, clips in enumerate(per) for A, a in clips]
        return [r[0] for r in rows], [r[1] for r in rows], [r[2] for r in rows]

    tag = (f"mixed k{BACKGROUND_KEY} n{speakers} s{WORLD_SEED} v{versions} {sr} {fps} {','.join(actions)} "
           f"{BACKGROUND_MIX_SNR_DB} b{BACKGROUND_SEED + 1} g{GEN_SR} take-length")
    return _cached_clips("background-mixed-targets", tag, features, build)


def one_onset_prefix(X: list[np.ndarray], y: list[str], groups: list[str], fps: float,
                     seconds: tuple[float, ...] = BACKGROUND_PREFIX_S, seed: int = BACKGROUND_SEED
                     ) -> tuple[list[np.ndarray], list[str], list[str]]:
    """Each event of ``X`` and one onset prefix of it (its first ``s`` seconds, ``s`` drawn from
    those of ``seconds`` shorter than the event, from a stream of ``seed`` and the event's index):
    every prefix length the live path asks is among the targets the limits are calibrated on, at
    a fifth of ``onset_prefixes``' events (``onset_prefixes``: all of them, for every event)."""
    rng = np.random.default_rng([int(seed), 0x9FE])
    Xo, yo, go = list(X), list(y), list(groups)
    for A, lab, g in zip(X, y, groups):
        ns = [max(3, int(round(s * fps))) for s in seconds]
        ns = [n for n in ns if n < len(A)]
        pick = int(rng.integers(0, 1 << 30))  # drawn for every event, so one event's length moves no other's draw
        if ns:
            Xo.append(A[:ns[pick % len(ns)]])
            yo.append(lab)
            go.append(g)
    return Xo, yo, go


def background_gate_clips(bank: Any, speakers: int = WORLD_SPEAKERS, n_jobs: int = 2,
                          worlds: tuple[int | None, ...] = SPEECH_GATE_WORLDS
                          ) -> tuple[list[np.ndarray], list[bool], list[str], list[str]]:
    """(event frames, is background, group, action or kind) the background gate learns from
    (``train_background_gate``): the world targets of ``worlds``, the bank's takes and the mixed
    targets, each with one onset prefix (``one_onset_prefix``), against the generated backgrounds."""
    acts = bank_actions(bank)
    X: list[np.ndarray] = []
    y: list[str] = []
    g: list[str] = []
    parts = [cached_world_clips(acts, bank.sr, bank.fps, bank.features, speakers, n_jobs, version=v)
             for v in dict.fromkeys(worlds)]
    parts += [bank_takes(bank), cached_mixed_targets(acts, bank.sr, bank.fps, bank.features, n_jobs=n_jobs)]
    for Xp, yp, gp in parts:
        X, y, g = X + list(Xp), y + list(yp), g + list(gp)
    X, y, g = one_onset_prefix(X, y, g, bank.fps)
    Xb, kb, gb = cached_background_clips(bank.sr, bank.fps, bank.features, n_jobs=n_jobs)
    return X + Xb, [False] * len(X) + [True] * len(Xb), g + gb, y + kb


def train_background_gate(bank: Any, speakers: int = WORLD_SPEAKERS, n_jobs: int = 2,
                          alpha: float = BACKGROUND_GATE_ALPHA) -> BackgroundGate:
    """A ``BackgroundGate`` on ``background_gate_clips(bank)``, its limit conformal at ``alpha``
    per action on speaker-disjoint out-of-fold target scores (``nsa.background_gate``), the
    events' features read from and added to ``gate_features_path`` (``fit_with_feature_cache``)."""
    X, is_bg, groups, labels = background_gate_clips(bank, speakers, n_jobs)
    return fit_with_feature_cache(BackgroundGate(bank.fps, alpha), X, is_bg, groups, labels, bank.features, n_jobs)


GATE_FEATURES_FILE = "nsa-background-gate-features"


def gate_features_path(gate: BackgroundGate, features: MfccConfig) -> Path:
    """Where ``fit_with_feature_cache`` keeps the gate's event features: keyed by what they depend
    on besides the frames: ``feature_key`` (the gate's version and rate), the versions of the
    speech gate's and the classifier's event features it includes (``speech_features``,
    ``clip_features``), and the front end's record."""
    from nsa.paths import cache_dir

    h = hashlib.sha256(f"{gate.feature_key()!r} speech v{SPEECH_GATE_VERSION} cf{CLIP_FEATURES_VERSION}".encode())
    h.update(json.dumps(front_end_record(features), sort_keys=True).encode())
    return cache_dir() / f"background-gate-features-{h.hexdigest()[:16]}.npz"


FEATURE_CHUNK = 500  # events per task of ``_features_on_cores`` (a pool task costs ~10 ms; an event ~2.5 ms)


def _gate_features(gate: BackgroundGate, X: list[np.ndarray]) -> list[np.ndarray]:
    return [gate.features(A) for A in X]


def _features_on_cores(gate: BackgroundGate, X: list[np.ndarray], n_jobs: int) -> list[np.ndarray]:
    """``gate.features`` of each event of ``X``, in chunks over ``n_jobs`` processes (the same
    function of the same frames in each: the numbers a single process computes, bit for bit)."""
    from nsa.parallel import run_tasks

    if len(X) <= FEATURE_CHUNK or n_jobs == 1:
        return _gate_features(gate, X)
    chunks = [X[i:i + FEATURE_CHUNK] for i in range(0, len(X), FEATURE_CHUNK)]
    per = run_tasks([(_gate_features, (gate, c)) for c in chunks], n_jobs, f"background gate features: {len(X)} events")
    return [np.asarray(f, dtype=float) for fs in per for f in fs]


def fit_with_feature_cache(gate: BackgroundGate, X: list[np.ndarray], is_bg: list[bool], groups: list[str],
                           labels: list[str], features: MfccConfig, n_jobs: int = 2) -> BackgroundGate:
    """``gate.fit(X, is_bg, groups, strata=labels)`` with each event's features taken from
    ``gate_features_path`` when an event of the same frames (content hash) is there, and every
    event's added to it after: features are a function of the frames alone, so the numbers, and so
    the gate, are the same bit for bit; a new bank's gate computes only its own takes' (the world's
    and the generated backgrounds' are every bank's), and the missing ones over ``n_jobs`` cores
    (``_features_on_cores``)."""
    from nsa.paths import build_lock
    from nsa.speech_gate import _FEATURE_MEMO

    path = gate_features_path(gate, features)
    fk = gate.feature_key()
    with build_lock(path):
        known: dict[tuple[tuple[int, ...], bytes], np.ndarray] = {}
        if path.is_file():
            try:
                _, arr = load_arrays(path, GATE_FEATURES_FILE, 1, required=("digests", "shapes", "features"),
                                     what="background gate features")
                known = {(tuple(int(v) for v in sh), d.tobytes()): f
                         for d, sh, f in zip(arr["digests"], arr["shapes"], arr["features"])}
            except (ModelFileError, KeyError, ValueError) as e:  # damaged or another layout: recomputed
                log.info("background gate features at %s not read (%s): computing them", path, e)
        keys = []
        todo: dict[tuple[tuple[int, ...], bytes], np.ndarray] = {}
        for A in X:
            a = np.ascontiguousarray(A, dtype=float)
            k = (a.shape, hashlib.sha256(a.data).digest())
            keys.append(k)
            if (fk, *k) in _FEATURE_MEMO:
                continue
            if k in known:
                f = np.array(known[k], dtype=float)
                f.flags.writeable = False
                _FEATURE_MEMO[(fk, *k)] = f
            else:
                todo[k] = a
        for k, f in zip(todo, _features_on_cores(gate, list(todo.values()), n_jobs)):
            f.flags.writeable = False
            _FEATURE_MEMO[(fk, *k)] = f
        gate.fit(X, is_bg, groups, strata=labels)
        F = gate.fit_features(X)  # the memo's, computed or read above
        rows = dict(zip(keys, F))
        rows.update({k: f for k, f in known.items() if k not in rows and len(f) == F.shape[1]})
        save_arrays(path, GATE_FEATURES_FILE, 1,
                    {"digests": np.array([np.frombuffer(k[1], dtype=np.uint8) for k in rows]),
                     "shapes": np.array([k[0] for k in rows], dtype=np.int64),
                     "features": np.stack(list(rows.values()))}, {"n": len(rows)})
    return gate


def background_gate_path(bank: Any, speakers: int = WORLD_SPEAKERS) -> Path:
    """Where ``default_background_gate`` caches the background gate of ``bank``: its key is the
    default classifier's and the gate's own version, budget and training sets."""
    from nsa.corpus.backgrounds import BACKGROUND_KEY
    from nsa.paths import cache_dir

    tag = (f"{_key(bank, speakers)} b{BACKGROUND_GATE_VERSION} a{BACKGROUND_GATE_ALPHA} k{BACKGROUND_KEY} "
           f"x{BACKGROUND_CLIPS} c{BACKGROUND_CROPS} s{BACKGROUND_SEED} m{BACKGROUND_MIX_SPEAKERS} "
           f"{BACKGROUND_MIX_SNR_DB} {BACKGROUND_PREFIX_S} one-prefix {BACKGROUND_CROP_S}")
    return cache_dir() / f"background-gate-{hashlib.sha256(tag.encode()).hexdigest()[:16]}.npz"


def with_default_background_gate(classifier: Any, bank: Any, on: bool, profile: Any = None,
                                 detector: Any = None) -> Any:
    """``classifier`` with ``default_background_gate(bank)`` attached when ``on`` (config/live.toml
    ``[select] background_gate``) and the default classifier is the one in use (a classifier, no
    speaker profile, no ``--detector`` file); else ``classifier`` as it is. The one condition replay
    and live (``nsa.cli``) and nsa synth's events path (``nsa.app.synthesize``) attach it on."""
    if not on or classifier is None or profile is not None or detector:
        return classifier
    return classifier.with_background_gate(default_background_gate(bank))


def default_background_gate(bank: Any, speakers: int = WORLD_SPEAKERS, n_jobs: int = 2) -> BackgroundGate | None:
    """``train_background_gate(bank)``, cached beside ``default_classifier``'s file; None where
    the default classifier has no speech gate (an adapted bank, a bank of fewer than two actions)."""
    if adaptation_clips(bank)[0] or len(bank_actions(bank)) < 2:
        return None
    return _cached(background_gate_path(bank, speakers), BackgroundGate.load,
                   lambda: train_background_gate(bank, speakers, n_jobs), "background gate",
                   f"training the background gate on generated backgrounds and the voice world ({speakers} speakers): "
                   "once per bank, then cached; under a minute on 2 cores")
