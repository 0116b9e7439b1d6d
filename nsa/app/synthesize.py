"""``nsa synth``: an audio file → a motion file with the best model of a bank (or one model file)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from nsa.errors import InputError
from nsa.hmm.bank import Bank
from nsa.hmm.synth import options_for
from nsa.io.audio import load_audio
from nsa.io.mocap import Motion, Tracks, write_motion, write_tracks
from nsa.markers import MARKER_NAMES
from nsa.prep.tracks import preprocessor_kind


def synthesize_file(model_path: str | Path, audio_path: str | Path, out_path: str | Path,
                    method: str = "avhmm+", model_name: str | None = None) -> dict[str, Any]:
    """Audio file → motion file (.c3d/.csv/.tsv); a tracks bank writes a tracks CSV with the
    channels it was trained on (``nsa.prep.tracks``).

    Returns a summary: frames, seconds, the model used, its selection margin, the bank's action
    guess, and the synthesis real-time factor.
    """
    opts = options_for(method)
    bank = Bank.load(model_path)
    kind = preprocessor_kind(bank.preprocessor)
    if kind == "tracks" and Path(out_path).suffix.lower() != ".csv":
        raise InputError(f"a tracks model ({len(bank.preprocessor.channels_)} channels) writes a "
                         f"tracks CSV; give -o FILE.csv", path=out_path, field="-o")
    audio = load_audio(audio_path, bank.sr)
    t0 = time.perf_counter()
    A = bank.audio_features(audio.samples)
    if model_name is None:
        name, margin = bank.select(A)
    else:
        name, margin = model_name, float("nan")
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
    if kind == "tracks":
        write_tracks(out_path, Tracks(bank.preprocessor.channels_, X[:, :, 0], bank.fps))
    else:
        write_motion(out_path, Motion(MARKER_NAMES, X, bank.fps))
    duration = len(A) / bank.fps
    return {"output": str(out_path), "frames": int(len(X)), "duration_s": duration,
            "model": name, "margin": margin, "action": action, "method": method, "kind": kind,
            "synthesis_s": seconds, "real_time_factor": seconds / duration if duration else 0.0,
            "finite": bool(np.isfinite(X).all()),
            # frames whose candidates were cut to SynthOptions.max_candidates (0: exact search)
            "capped_frames": syn.capped_frames}
