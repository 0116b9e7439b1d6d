"""Replay a recorded clip: offline synthesis, then playback on a backend in sync with the audio.

Offline (the whole clip is known): the live event detector segments the clip, each event's
features choose its action and bank model (``nsa.live.choose.choose_model``) and are
synthesised; silence and ``other`` rest at the neutral face; the retarget maps the markers to
servo angles (a tracks bank's channels go through its tracks driver,
``nsa.retarget_tracks.TracksServos``). With ``caps`` the servo trajectory is first planned within
the servos' speed and acceleration caps (``nsa.motion.plan.plan_offline``, from the rest pose),
so the gate stays a backstop instead of shaping the motion. The trajectory is written (servo CSV
in radians with a header of servo names, markers as C3D or a tracks bank's channels as tracks
CSV) before anything moves, then played through the safety gate at the frame rate
(``nsa.live.drive.play_frames``), optionally with the audio (``play_audio`` is started at frame
0). The gate, the retarget and the audio player are passed in.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from nsa.classify import ActionClassifier
from nsa.hmm.synth import options_for
from nsa.io.audio import load_audio
from nsa.io.mocap import Motion, Tracks, write_c3d, write_tracks
from nsa.io.servocsv import write_servo_csv
from nsa.live.choose import choose_model
from nsa.live.drive import play_frames
from nsa.live.pipeline import check_servos
from nsa.live.ports import Gate, ModelBank, Retargeter
from nsa.live.timing import CycleTimer, FrameClock
from nsa.markers import MARKER_NAMES
from nsa.motion.plan import Caps, plan_offline
from nsa.prep.tracks import TracksPreprocessor


# An event whose frames lie this far outside the chosen model's audio (``far_fraction``) is not
# matched frame by frame: the fallback renders the model's state means along its Viterbi path
# (the action's typical trajectory, without the partition search that far-off audio misleads).
OOD_FALLBACK_FRACTION = 0.5
_FADE = 6  # frames of cross-fade between rest and an animated event at each edge


def synthesize_clip(bank: ModelBank, samples: np.ndarray, classifier: ActionClassifier | None = None,
                    bank_weight: float = 0.0, min_confidence: float = 0.0,
                    detect: Mapping[str, float] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """Markers (T, 30, 3) mm (a tracks bank: channels (T, C, 1)) for a mono clip at the bank's
    rate, and what was chosen.

    The live event detector segments the clip; each event gets its own action, model and
    confidence (``choose_model`` on the event's frames) and its own synthesis; frames outside
    events, and events that are ``other``, below ``min_confidence`` or without a model, rest
    at the bank's neutral face. ``detect``: the event detector's settings (``[detect]`` of
    config/live.toml, with a speaker profile's room thresholds on top); without it the detector's
    defaults. ``info["events"]`` lists every event; the top-level fields are
    those of the first animated event (``action`` "none" when nothing was animated).
    """
    from nsa.hmm.synth import far_fraction
    from nsa.live.events import EventDetector, detect_events
    from nsa.live.pipeline import bank_neutral_face

    A = bank.audio_features(samples)
    fps = float(bank.fps)
    markers = np.repeat(bank_neutral_face(bank)[None], len(A), axis=0)
    t0 = time.perf_counter()
    events = []
    first: dict[str, Any] | None = None
    for ev in detect_events(A[:, 0], EventDetector(fps=fps, **dict(detect or {}))):
        Ae = A[ev.onset:ev.offset]
        choice = choose_model(bank, Ae, classifier, bank_weight)
        animated = (choice.model is not None and choice.action not in ("other", "unknown")
                    and choice.confidence >= min_confidence)
        model = choice.model or bank.select(Ae)[0]
        ood = far_fraction(bank.model(model), Ae)
        synthesis = None
        if animated:
            syn = bank.synthesizer(model, options_for("avhmm+"))
            if ood > OOD_FALLBACK_FRACTION:
                synthesis = "fallback:state_means"
                X = syn.to_markers(syn.state_means(Ae))
            else:
                synthesis = "avhmm+"
                X = syn.synthesize(Ae)
            n = len(X)
            w = np.minimum(1.0, np.minimum(np.arange(1, n + 1), np.arange(n, 0, -1)) / _FADE)
            markers[ev.onset:ev.offset] = w[:, None, None] * X + (1 - w[:, None, None]) * markers[ev.onset:ev.offset]
        row = {"start_s": ev.onset / fps, "end_s": ev.offset / fps, "action": choice.action,
               "confidence": float(choice.confidence), "animated": bool(animated),
               "model": model if animated else None, "ood_fraction": float(ood),
               "synthesis": synthesis, "probs": choice.probs}
        events.append(row)
        if animated and first is None:
            first = row
    top = ({"action": first["action"], "model": first["model"], "confidence": first["confidence"],
            "probs": first["probs"]} if first else
           {"action": "none", "model": None, "confidence": 0.0, "probs": {}})
    info = {**top, "frames": len(A), "synth_s": time.perf_counter() - t0, "events": events,
            "ood_fallback_fraction": OOD_FALLBACK_FRACTION}
    return markers, info


def replay(audio_path: str | Path, bank: ModelBank, retarget: Retargeter, gate: Gate, out_dir: str | Path, *,
           classifier: ActionClassifier | None = None, bank_weight: float = 0.0, paced: bool = True,
           play_audio: Callable[[np.ndarray, int], Any] | None = None,
           frame_clock: FrameClock | None = None, caps: Caps | None = None,
           detect: Mapping[str, float] | None = None,
           progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Synthesise ``audio_path`` and play it through ``gate``; returns a JSON-able summary.
    ``caps`` (``gate.servo_names`` order): plan the trajectory within them first."""
    names = check_servos(retarget, gate)
    say = progress or (lambda msg: None)
    with threadpool_limits(limits=1, user_api="blas"):  # small matrices: see nsa.live.pipeline
        audio = load_audio(audio_path, sr=bank.sr)
        say(f"synthesising {audio.duration:.2f} s of {Path(audio_path).name}")
        markers, info = synthesize_clip(bank, audio.samples, classifier, bank_weight, detect=detect)
        q = retarget.markers_to_servos(markers)
        fps = float(bank.fps)
        if caps is not None:
            q = plan_offline(q, caps, 1.0 / fps, start=retarget.neutral_q_)
        out = Path(out_dir)
        servo_csv = write_servo_csv(out / "servos.csv", names, q, fps)
        prep = bank.preprocessor
        if isinstance(prep, TracksPreprocessor):
            frames_file = {"tracks": str(write_tracks(out / "tracks.csv", Tracks(
                tuple(prep.channels_), markers[:, :, 0], fps)))}
        else:
            frames_file = {"markers": str(write_c3d(out / "markers.c3d", Motion(MARKER_NAMES, markers, fps)))}
        say(f"{len(info['events'])} event(s), {sum(e['animated'] for e in info['events'])} animated; "
            f"first: {info['action']} ({info['confidence']:.2f}) -> model {info['model']}; "
            f"playing {len(q)} frames")
        timer = CycleTimer(1.0 / fps) if paced else None
        t0 = time.perf_counter()
        played = play_frames(gate, q, timer=timer, frame_clock=frame_clock,
                             on_start=None if play_audio is None else lambda: play_audio(audio.samples, audio.sr))
        wall = time.perf_counter() - t0
    done = played.sent
    sent_csv = write_servo_csv(out / "servos_sent.csv", names, done, fps)
    lo, hi = retarget.limits_[:, 0], retarget.limits_[:, 1]
    ok = np.isfinite(done).all(axis=1)
    violations = int(np.sum((done[ok] < lo - 1e-9) | (done[ok] > hi + 1e-9)))
    summary = {"audio": str(audio_path), "duration_s": audio.duration, **info,
               "frames_played": played.frames, "stop_reason": played.stop_reason or "end of clip",
               "wall_s": wall, "limit_violations": violations, "planned": caps is not None,
               "max_abs_sent_minus_target_rad":
                   float(np.nanmax(np.abs(done - q[:played.frames]))) if played.frames else 0.0,
               "files": {"servos": str(servo_csv), "servos_sent": str(sent_csv), **frames_file},
               "gate": gate.stats.as_dict()}
    if timer:
        summary["timer"] = timer.stats()
    return summary
