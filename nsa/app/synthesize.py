"""``nsa synth``: an audio file → a motion file from a bank (or one model file).

A bank of the nonverbal actions (two or more of laugh/cry/sneeze/yawn) synthesises **per event**,
as ``nsa replay`` does (``nsa.live.replay.synthesize_clip``): the live event detector segments the
clip, each event gets its own action, model and confidence (the action classifier: ``detector``
or the bank's default one, ``nsa.hmm.bank_classifier``) and its own avhmm+ synthesis (a blend of
the action's near-tied models), and silence and ``other`` rest at the bank's neutral face; the
summary lists the ``events``. The paper's path, one model for the whole clip, is taken with
``whole_clip``, a ``model_name``, the paper's method (``avhmm``), a one-model file, or a bank of
other labels (speech); ``segmentation`` says which path ran.

A speaker profile (``nsa enroll``) made from this bank is used as ``nsa replay`` uses it: its
adapted bank, and on the events path its classifier and its room's detector thresholds. The
active profile is used only when it was made from the given bank (``nsa synth`` always names its
bank, often not the default one); a profile given by name for another bank is refused.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from nsa.arkit import clip_weights
from nsa.errors import InputError, ModelFileError
from nsa.hmm.bank import Bank
from nsa.hmm.bank_classifier import bank_actions
from nsa.hmm.synth import options_for
from nsa.io.audio import load_audio
from nsa.io.mocap import Motion, Tracks, check_live_link, write_live_link, write_motion, write_tracks
from nsa.markers import MARKER_NAMES
from nsa.prep.tracks import preprocessor_kind
from nsa.profile import Profile


def segmentation(bank: Bank, method: str, model_name: str | None, whole_clip: bool) -> str:
    """``"events"`` or why the whole clip is synthesised with one model (module docstring)."""
    if whole_clip:
        return "whole_clip"
    if model_name is not None:
        return "whole_clip:model_name"
    if method != "avhmm+":
        return "whole_clip:method"
    if len(bank) == 1:
        return "whole_clip:one_model"
    if len(bank_actions(bank)) < 2:
        return "whole_clip:not_nonverbal"
    return "events"


def synthesize_file(model_path: str | Path, audio_path: str | Path, out_path: str | Path,
                    method: str = "avhmm+", model_name: str | None = None, *, whole_clip: bool = False,
                    detector: str | Path | None = None, profile: Profile | None = None,
                    profile_named: bool = False, compensate: str | None = None,
                    live_link: bool = False) -> dict[str, Any]:
    """Audio file → motion file (.c3d/.csv/.tsv); a tracks bank writes a tracks CSV with the
    channels it was trained on (``nsa.prep.tracks``), or with ``live_link`` (a blendshape bank)
    Live Link Face's CSV layout (``nsa.io.mocap.write_live_link``), which engines import.

    Returns a summary: frames, seconds, the model used, its selection margin, the bank's action
    guess, the synthesis real-time factor and ``segmentation``; per event (module docstring) also
    ``events`` (``nsa replay --json``'s keys), the top-level ``model``/``action``/``confidence``
    being the first animated event's (``action`` "none" and ``model`` null when nothing was
    animated; ``margin`` null). ``profile`` (with ``profile_named`` when the user named it rather
    than it being the active one): module docstring; the summary's ``profile`` is the path of the
    one used, ``profile_skipped`` why the active one was not (else null). ``compensate``
    (``reverb``, ``reverb+noise``, ``noise``; opt-in, per event only): each event's models
    compensated for its room and noise (``nsa.hmm.compensate``), recorded as the events'
    ``compensation``.
    """
    from nsa.hmm.train import is_default_model, resolve_bank

    opts = options_for(method)
    default = is_default_model(model_path)
    bank = resolve_bank(model_path)
    if not default:
        from nsa.app.front_end_note import say_front_end

        say_front_end(bank, model_path)
    profile, skipped = _profile_for(bank, model_path, profile, profile_named)
    if profile is not None:
        bank = profile.load_bank()
    kind = preprocessor_kind(bank.preprocessor)
    if kind == "tracks" and Path(out_path).suffix.lower() != ".csv":
        raise InputError(f"a tracks model ({len(bank.preprocessor.channels_)} channels) writes a "
                         f"tracks CSV; give -o FILE.csv", path=out_path, field="-o")
    if live_link and kind != "tracks":
        raise InputError("Live Link Face's layout holds blendshape weights, and this model synthesises "
                         "markers; drop --live-link (or train on a blendshape capture)", field="--live-link")
    if live_link:  # before the synthesis, not after it
        check_live_link(bank.preprocessor.channels_, bank.fps, out_path)
    audio = load_audio(audio_path, bank.sr, min_duration_s=1.0 / bank.fps)
    how = segmentation(bank, method, model_name, whole_clip)
    if detector is not None and how != "events":
        raise InputError(f"a detector chooses each event's action, and this clip is synthesised whole "
                         f"({how}); drop --detector", field="--detector")
    if compensate is not None and how != "events":
        raise InputError(f"compensation is chosen per event, and this clip is synthesised whole ({how}); "
                         f"drop --compensate", field="--compensate")
    used = {"profile": None if profile is None else str(profile.path), "profile_skipped": skipped}
    if how == "events":
        return {**_per_event(bank, audio.samples, out_path, kind, detector, profile, compensate,
                             default=str(model_path) if default and profile is None else None,
                             live_link=live_link), **used}
    t0 = time.perf_counter()
    A = bank.audio_features(audio.samples)
    margin: float | None
    if model_name is None:
        name, margin = bank.select(A)
    else:
        name, margin = model_name, None  # not selected: no margin (NaN is not JSON)
    syn = bank.synthesizer(name, opts)
    X = syn.synthesize(A)
    seconds = time.perf_counter() - t0
    if model_name is None or len(bank) == 1:
        # the bank's action guess is the action of its best model: no second scoring pass
        action = bank.entries[name].action
    else:
        try:
            action = bank.classify_action(A)[0]
        except InputError:
            action = None
    _write(out_path, bank, kind, X, live_link)
    duration = len(A) / bank.fps
    return {"output": str(out_path), "frames": int(len(X)), "duration_s": duration,
            "model": name, "margin": margin, "action": action, "method": method, "kind": kind,
            "synthesis_s": seconds, "real_time_factor": seconds / duration if duration else 0.0,
            "finite": bool(np.isfinite(X).all()),
            # frames whose candidates were cut to SynthOptions.max_candidates (0: exact search)
            "capped_frames": syn.capped_frames, "segmentation": how, **used}


def _profile_for(bank: Bank, model_path: str | Path, profile: Profile | None,
                 named: bool) -> tuple[Profile | None, str | None]:
    """The profile to use and, when the active one is passed over, why."""
    if profile is None:
        return None, None
    try:
        profile.check_bank(bank, str(model_path))
    except ModelFileError:
        if named:
            raise
        return None, f"the active profile {profile.name!r} was made for another bank or front end"
    return profile, None


def _write(out_path: str | Path, bank: Bank, kind: str, X: np.ndarray, live_link: bool = False) -> None:
    if kind == "tracks":
        names = bank.preprocessor.channels_
        tracks = Tracks(names, clip_weights(names, X[:, :, 0]), bank.fps)
        (write_live_link if live_link else write_tracks)(out_path, tracks)
    else:
        # a bank trained on a reduced marker set writes its own markers (nsa.prep.pipeline)
        write_motion(out_path, Motion(tuple(getattr(bank.preprocessor, "markers_", MARKER_NAMES)), X, bank.fps))


def _check_detector_front_end(classifier: Any, bank: Bank, detector: str | Path) -> None:
    """The classifier is fed the bank's features (one MFCC stream serves both), so a detector
    trained on other front-end settings (another ``[features]``, or kept across an upgrade that
    changed the default) would classify features it never saw: refused, with what rebuilds it."""
    from dataclasses import asdict

    from nsa.errors import ModelFileError

    mine, banks = asdict(classifier.features), asdict(bank.features)
    if mine != banks:
        diff = ", ".join(f"{k} {mine[k]!r}, the bank's {banks[k]!r}" for k in sorted(mine) if mine[k] != banks[k])
        raise ModelFileError(f"trained on other audio features than the bank computes ({diff}): retrain it with "
                             f"the bank's [features] in config/model.toml (nsa detect train DIR -o {detector}), "
                             "or pass --model the bank it was made with", path=detector, field="features")


def bank_and_classifier(bank: Bank, detector: str | Path | None = None, profile_classifier: Any = None,
                        *, default: str | None = None) -> tuple[Bank, Any]:
    """The bank and classifier replay, live and synth choose actions with: ``detector``'s file, else
    the profile's classifier, else the bank's default (``nsa.hmm.bank_classifier``: the voice world
    and the bank's takes; the bank's likelihoods alone rank voices, not actions, on real voices).
    ``default`` (``bank`` is that default bank, ``nsa.hmm.train.DEFAULT_MODELS``): ``bank``'s audio
    widened to the voice world (``nsa.hmm.world_bank``) *after* the classifier is chosen, because
    the default classifier is keyed by the bank's training audio as trained (one file for the
    markers and the tracks default, whose audio is the same)."""
    from nsa.classify import ActionClassifier

    if detector:
        classifier = ActionClassifier.load(detector)
        _check_detector_front_end(classifier, bank, detector)
    elif profile_classifier is not None:
        classifier = profile_classifier
    else:
        from nsa.hmm.bank_classifier import default_classifier

        classifier = default_classifier(bank)
    if default is not None:
        from nsa.hmm.world_bank import world_adapted

        bank = world_adapted(bank)
    return bank, classifier


def _per_event(bank: Bank, samples: np.ndarray, out_path: str | Path, kind: str,
               detector: str | Path | None, profile: Profile | None,
               compensate: str | None = None, *, default: str | None = None,
               live_link: bool = False) -> dict[str, Any]:
    """The events path: segmented and chosen as ``nsa replay`` does, with the live path's
    detector settings (``[detect]`` of config/live.toml, the profile's room on top). ``default``
    (MODEL a default bank's name): its classifier and widened audio as replay and live take the
    default bank (``bank_and_classifier``)."""
    from threadpoolctl import threadpool_limits

    from nsa.hmm.compensate import Compensation
    from nsa.live.config import LiveConfig
    from nsa.live.replay import synthesize_clip

    compensation = Compensation.parse(compensate) if compensate is not None else None
    bank, classifier = bank_and_classifier(bank, detector, None if profile is None else profile.classifier,
                                           default=default)
    live_cfg = LiveConfig.load()
    from nsa.hmm.bank_classifier import with_default_background_gate  # as replay and live attach it (nsa.cli)

    classifier = with_default_background_gate(classifier, bank, live_cfg.background_gate, profile, detector)
    detect = dict(live_cfg.detect)
    if profile is not None:
        detect = profile.detector_settings(detect)
    with threadpool_limits(limits=1, user_api="blas"):  # small matrices: see nsa.live.pipeline
        t0 = time.perf_counter()
        X, info = synthesize_clip(bank, samples, classifier, detect=detect, compensation=compensation)
        seconds = time.perf_counter() - t0
    _write(out_path, bank, kind, X, live_link)
    duration = len(X) / bank.fps
    return {"output": str(out_path), "frames": int(len(X)), "duration_s": duration,
            "model": info["model"], "margin": None, "action": info["action"],
            "confidence": info["confidence"], "method": "avhmm+", "kind": kind,
            "synthesis_s": seconds, "real_time_factor": seconds / duration if duration else 0.0,
            "finite": bool(np.isfinite(X).all()), "capped_frames": info["capped_frames"],
            "segmentation": "events", "events": info["events"], "models": info["models"],
            "blend": info["blend"], "ood_fallback_fraction": info["ood_fallback_fraction"]}
