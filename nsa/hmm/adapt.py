"""MAP adaptation of a bank's audio emissions to a user's recordings (speaker and channel
adaptation, the standard one for HMM systems: Gauvain & Lee 1994).

For each model, the state posteriors of the adaptation clips under its audio HMM give per-state
statistics (occupancy ``N``, first and second moments); each state's audio mean and covariance
move toward them in proportion to how much data they saw:

    μ̂ = (τ μ + Σ γ a) / (τ + N)
    Σ̂ = (τ (Σ + μ μᵀ) + Σ γ a aᵀ) / (τ + N) − μ̂ μ̂ᵀ

with ``τ`` (``relevance``) frames of prior weight: a state the clips never visit keeps its
parameters. A few EM passes re-estimate the posteriors under the adapted model. The training
frames' paired audio in each state's partition moves by the same mean shift, so the low-level
search's audio costs follow the adapted means. The visual side (visual HMM, transitions,
partitions, training motion) is untouched, and the result is an ordinary bank.

Which models a clip adapts: a labelled clip (one of ACTIONS) adapts every model of its action;
an unlabelled clip adapts the models of the action the bank itself picks for it (``None`` label).

The selection is adapted too: the labelled clips' frames go into the adapted bank
(``Bank.adaptation``), and the bank's default action classifier (``nsa.hmm.bank_classifier``,
what replay and live use without a profile) is trained on them instead of the synthetic takes.
Measured on ../shared/data/nonverbal (docs/results/real_voices.md): the adapted likelihoods
alone pick the action of another fold's speakers 35-62 % right, the clips' classifier 81-92 %.

``speaker_normalised`` (research, not what ``nsa adapt`` does): per-clip cepstral mean (and
variance) normalisation to the bank's reference before adapting and scoring. Nearly every real
speaker there has clips of one action only, so per-action MAP teaches an action's models those
speakers' voices; normalising first makes the adapted bank a better action expert (alone 44 % ->
50-56 %, on a synthetic world with one action per speaker 53 % -> 69 %), but fusing it with the
classifier gains about one clip in 80 (docs/results/adapted_fusion.md), so the shipped choice
after adapting stays the classifier's. Session 20 chose among such variants on a synthetic
analogue (docs/results/fusion_synthetic.md); the chosen one, per-clip offsets estimated against
each model (``nsa.research.speaker_bias``), gained nothing on the real folds; nor did session 23's
one pooled HMM per action (``nsa.research.action_expert``, chosen the same way): alone it ranks
actions no better than the adapted bank.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.special import logsumexp

from nsa.errors import InputError
from nsa.hmm import gauss
from nsa.hmm.avhmm import AVHMM
from nsa.markers import ACTIONS

log = logging.getLogger(__name__)

RELEVANCE = 16.0   # τ: frames of prior weight per state
N_ITER = 3


ACTIVE_NATS = 10.0 / (10.0 / np.log(10.0))  # frames 10 dB above the floor (column 0) count as voice


def _active(A: np.ndarray) -> np.ndarray:
    on = A[:, 0] >= ACTIVE_NATS
    return A[on] if on.sum() >= 3 else A


def reference_cepstra(bank: Any) -> np.ndarray:
    """``(2, D - 1)``: the mean and the standard deviation of the cepstra (columns 1..) over the
    active frames of the bank's training voices, averaged over its models: where a
    speaker-normalised clip is put (``speaker_normalised``)."""
    act = [_active(e.model.train_audio_)[:, 1:] for e in bank.entries.values()]
    return np.array([np.mean([a.mean(axis=0) for a in act], axis=0), np.mean([a.std(axis=0) for a in act], axis=0)])


NORMALISATIONS = ("none", "mean", "cmvn")


def speaker_normalised(A: np.ndarray, reference: np.ndarray, how: str = "cmvn") -> np.ndarray:
    """``A`` with its cepstra's mean over the active frames moved to the reference mean
    (``how="mean"``), and also their spread to the reference spread (``"cmvn"``): per-clip
    cepstral mean (and variance) normalisation, which removes the speaker's long-term spectrum
    and the channel (a fixed filter is a constant cepstral offset) before the bank sees the clip,
    so that an action's models, MAP-adapted to few speakers, learn the action rather than those
    voices. ``reference``: ``reference_cepstra``. The energy column is untouched."""
    if how not in NORMALISATIONS:
        raise ValueError(f"how must be one of {NORMALISATIONS}, not {how!r}")
    A = np.asarray(A, dtype=float)
    out = A.copy()
    if how == "none":
        return out
    on = _active(A)[:, 1:]
    scale = reference[1] / np.maximum(on.std(axis=0), 1e-3) if how == "cmvn" else 1.0
    out[:, 1:] = (A[:, 1:] - on.mean(axis=0)) * scale + reference[0]
    return out


def state_posteriors(model: AVHMM, A: np.ndarray) -> np.ndarray:
    """``γ_t(j)`` of the audio HMM on ``A`` by forward-backward in the log domain: ``(T, K)``.

    The recursions are hmmlearn's compiled ones (``_hmmc.forward_log``/``backward_log``, what
    ``GaussianHMM.predict_proba`` runs): a per-frame Python loop made ``nsa adapt`` take minutes.
    """
    from hmmlearn import _hmmc

    lb = np.ascontiguousarray(model.audio_log_frameprob(A), dtype=np.float64)
    start = np.ascontiguousarray(model.startprob_, dtype=np.float64)
    trans = np.ascontiguousarray(model.transmat_, dtype=np.float64)
    _, fwd = _hmmc.forward_log(start, trans, lb)
    bwd = _hmmc.backward_log(start, trans, lb)
    g = fwd + bwd
    return np.exp(g - logsumexp(g, axis=1, keepdims=True))


def adapt_model(model: AVHMM, A_list: Sequence[np.ndarray], relevance: float = RELEVANCE,
                n_iter: int = N_ITER) -> AVHMM:
    """A copy of ``model`` with its audio emissions MAP-adapted to the clips ``A_list``."""
    if not A_list:
        return model
    out = copy.deepcopy(model)
    mu0, cov0 = model.audio_means_.copy(), model.audio_covars_.copy()
    floor = model.audio_min_covar * np.var(model.train_audio_, axis=0).mean()
    for _ in range(n_iter):
        K, D = mu0.shape
        N, F, S = np.zeros(K), np.zeros((K, D)), np.zeros((K, D, D))
        for A in A_list:
            A = out.check_audio(A)
            g = state_posteriors(out, A)
            N += g.sum(0)
            F += g.T @ A
            S += np.einsum("tk,ti,tj->kij", g, A, A)
        w = (relevance + N)[:, None]
        mu = (relevance * mu0 + F) / w
        second = relevance * (cov0 + np.einsum("ki,kj->kij", mu0, mu0)) + S
        cov = second / w[:, :, None] - np.einsum("ki,kj->kij", mu, mu)
        out.audio_means_ = mu
        out.audio_covars_ = gauss.floor_eigenvalues(cov, max(floor, 1e-9))
        out.__dict__.pop("_audio_chols", None)
    out.train_audio_ = model.train_audio_ + (out.audio_means_ - mu0)[model.labels_]
    out.validate()
    return out


def adapt_bank_features(bank: Any, clips: Sequence[tuple[np.ndarray, str | None]],
                        relevance: float = RELEVANCE, n_iter: int = N_ITER) -> Any:
    """A new bank whose models' audio is adapted to ``clips``: (front-end features ``(T, D)`` as
    ``bank.audio_features`` gives them, label in ACTIONS or None for "the bank decides")."""
    from nsa.hmm.bank import AdaptationClips, Bank, BankEntry

    if not clips:
        raise InputError("no clips to adapt to", field="clips")
    by_action: dict[str, list[np.ndarray]] = {}
    for A, label in clips:
        if label is not None and label not in ACTIONS:
            raise InputError(f"unknown label {label!r}; expected one of {list(ACTIONS)} or None",
                             field="label")
        act = label if label is not None else bank.classify_action(A)[0]
        by_action.setdefault(act, []).append(np.asarray(A, dtype=float))
    entries = []
    for name, e in bank.entries.items():
        data = by_action.get(e.action, []) if e.action is not None else [a for v in by_action.values() for a in v]
        model = adapt_model(e.model, data, relevance, n_iter) if data else e.model
        meta = dict(e.meta)
        if data:
            meta["adapted"] = {"clips": len(data), "frames": int(sum(len(a) for a in data)),
                               "relevance": relevance, "n_iter": n_iter}
        entries.append(BankEntry(name, model, e.person, e.action, e.sex, meta))
    labelled = [(np.asarray(A, dtype=float), lab) for A, lab in clips if lab is not None]
    if bank.adaptation is not None:  # adapting an adapted bank: its earlier clips stay
        labelled = bank.adaptation.clips() + labelled
    return Bank(entries, bank.preprocessor, bank.features, bank.sr, bank.fps, bank.mode,
                AdaptationClips.from_clips(labelled) if labelled else None)


def adaptation_clips(folder: str | Path) -> list[tuple[Path, str | None]]:
    """Audio files to adapt to: ``folder/<label>/*`` (labels outside ACTIONS are skipped, said in a
    warning: the bank has no model of them), or files directly in ``folder`` (unlabelled). A
    sub-folder named like a label but not one (``Laugh/``, ``yawns/``, ``sneze/``) is an
    InputError naming it: skipped, the user's clips of that action would be missing from the
    adapted bank with only a warning to say so. Files nsa does not read are named in a warning
    (``nsa.io.audio_folders.audio_files``)."""
    from nsa.io.audio_folders import audio_files, label_near_miss, near_miss_message

    folder = Path(folder)
    if not folder.is_dir():
        raise InputError("not a folder of audio clips", path=folder)
    named = folder.name if folder.name in ACTIONS else label_near_miss(folder.name)
    if named is not None and not any(p.is_dir() for p in folder.iterdir()):
        # `nsa adapt BANK my_clips/cry` reads as "these are cries"; its clips are unlabelled
        log.warning("%s: clips directly in a folder are unlabelled (the bank picks each one's action), even in "
                    "one named %s/; to adapt them as %s give the folder above it ('%s')", folder, folder.name,
                    named, folder.parent)
    out: list[tuple[Path, str | None]] = []
    for sub in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
        meant = label_near_miss(sub.name)
        if meant is not None:
            raise InputError(near_miss_message(sub.name, meant), path=sub)
        clips = audio_files(sub)
        if sub.name in ACTIONS:
            if not clips:
                log.warning("%s: no clips in it: the bank's %s models are not adapted", sub, sub.name)
            out += [(p, sub.name) for p in clips]
        elif clips:  # said, not silently dropped: a user's cough/ or other/ is for the classifier
            # where such sounds do count: both read a sub-folder that is no action as `other` (so
            # `detect train DIR --other DIR/other` would train these clips twice)
            log.warning("%s: skipping %s/ (%d clips): nsa adapt adapts the bank's %s models only; "
                        "nsa enroll --from '%s' and nsa detect train '%s' train such a folder as 'other' "
                        "(sounds not animated)", folder, sub.name, len(clips), "/".join(ACTIONS), folder, folder)
    out += [(p, None) for p in audio_files(folder)]
    if not out:
        raise InputError(f"no audio clips in {'/'.join(ACTIONS)} sub-folders or in the folder "
                         "itself", path=folder)
    return out


def unusable(samples: np.ndarray, sr: int, A: np.ndarray, fps: float, floor_dbfs: float) -> str | None:
    """Why a clip (its ``samples`` at ``sr``, its front-end frames ``A``) teaches the bank nothing, or
    None: fewer than 3 frames (no HMM path; 50 ms at 60 fps), or silence, every sample below the
    front end's minimum floor ``floor_dbfs`` (``MfccConfig.min_floor_dbfs``, -70 dBFS: what the
    front end reads as no sound), which adapted in would teach the action's models silence and,
    stored in the bank, the classifier that silence is that action. Only the samples decide
    silence: a clip trimmed to start on its loudest frame, or a steady sound, holds no frame above
    its own tracked floor and is still a sound."""
    if len(A) < 3:
        return f"{1000 * len(samples) / sr:.0f} ms long, shorter than 3 motion frames ({1000 * 3 / fps:.0f} ms)"
    peak = float(np.max(np.abs(samples))) if len(samples) else 0.0
    if peak < 10 ** (floor_dbfs / 20):
        said = f"peaks at {20 * np.log10(peak):.0f} dBFS" if peak > 0 else "every sample is zero"
        return f"silence ({said}, below the front end's {floor_dbfs:g} dBFS floor)"
    return None


def classifier_note(adapted: Any) -> tuple[list[str], str | None]:
    """The actions the adapted bank's default classifier learns from the user's clips (what
    replay and live use without a profile), and a warning when that is not every action of the
    bank: it learns an action from ``MIN_CLIPS`` labelled clips and needs two such actions, else
    it stays the default classifier of synthetic voices (the clips change only the likelihoods);
    when it does learn some, it knows only those, so the others' sounds are called one of them."""
    from nsa.hmm.bank_classifier import MIN_CLIPS, adaptation_clips as classifier_clips, bank_actions

    learnt = sorted(set(classifier_clips(adapted)[1]))
    if adapted.adaptation is None:  # no labelled clips: nothing for the classifier to learn
        return learnt, None
    missing = [a for a in bank_actions(adapted) if a not in learnt]
    if not missing:
        return learnt, None
    labels = list(adapted.adaptation.labels)
    have = ", ".join(f"{a} {labels.count(a)}" for a in missing)
    if not learnt:
        return learnt, (f"the classifier that chooses the action (replay and live without a profile) learns your "
                        f"clips only when two actions or more have {MIN_CLIPS} clips each (here: {have}): this "
                        "bank keeps the default classifier of synthetic voices")
    return learnt, (f"the classifier that chooses the action (replay and live without a profile) learns "
                    f"{', '.join(learnt)} from your clips and only those: a {' or '.join(missing)} will be called "
                    f"one of them (clips: {have}; it needs {MIN_CLIPS} of an action to learn it)")


def adapt_bank(bank: Any, folder: str | Path, relevance: float = RELEVANCE,
               n_iter: int = N_ITER) -> tuple[Any, dict[str, Any]]:
    """``nsa adapt``: the bank adapted to the clips of ``folder`` and a summary. A clip that
    cannot be read is an InputError naming it; one that teaches nothing (``unusable``) is skipped,
    named in a warning and in the summary's ``skipped``."""
    from nsa.io.audio import load_audio

    t0 = time.perf_counter()
    files = adaptation_clips(folder)
    clips, skipped = [], []
    for p, lab in files:
        audio = load_audio(p, bank.sr)
        A = bank.audio_features(audio.samples)
        why = unusable(audio.samples, audio.sr, A, bank.fps, bank.features.min_floor_dbfs)
        if why is None:
            clips.append((A, lab))
        else:
            log.warning("%s: skipped: %s", p, why)
            skipped.append({"clip": str(p), "why": why})
    if not clips:
        raise InputError(f"none of the {len(files)} clips can be adapted to (each skipped, said above)",
                         path=folder)
    adapted = adapt_bank_features(bank, clips, relevance, n_iter)
    learnt, note = classifier_note(adapted)
    if note is not None:
        log.warning("%s: %s", folder, note)
    if learnt:
        # the default classifier's speech and background gates are trained on synthetic voices and
        # are not attached to one learnt from a user's clips (bank_classifier): said, as a babble-only
        # clip that the default bank leaves at rest then animates (a 9.75 s yawn, checked)
        log.warning("%s: the classifier learnt from your clips knows only %s and no 'other': speech, coughs "
                    "and room noise will be animated as one of them (nsa enroll makes a profile that learns "
                    "your 'other' too)", folder, ", ".join(learnt))
    summary = {"clips": len(clips), "labelled": sum(lab is not None for _, lab in clips),
               # this run's: an adapted bank's models keep their earlier meta["adapted"] (counting it
               # said "adapted 32 of 32 models" for one clip that one action's 8 took)
               "models_adapted": sum(adapted.entries[n].model is not e.model for n, e in bank.entries.items()),
               "relevance": relevance, "n_iter": n_iter, "skipped": skipped,
               "classifier_actions": learnt,
               "seconds": round(time.perf_counter() - t0, 3)}
    return adapted, summary
