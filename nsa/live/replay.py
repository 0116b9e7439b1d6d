"""Replay a recorded clip: offline synthesis, then playback on a backend in sync with the audio.

Offline (the whole clip is known): the clip's MFCCs choose the action and the bank model
(``nsa.live.choose.choose_model``), the synthesiser makes markers, the retarget maps them to
servo angles. With ``caps`` the servo trajectory is first planned within the servos' speed and acceleration
caps (``nsa.motion.plan.plan_offline``, from the rest pose), so the gate stays a backstop instead
of shaping the motion. The trajectory is written (servo CSV in radians with a header of servo
names, markers as C3D) before anything moves, then played through the safety gate at the frame rate
(``nsa.live.drive.play_frames``), optionally with the audio (``play_audio`` is started at frame
0). The gate, the retarget and the audio player are passed in.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from nsa.classify import ActionClassifier
from nsa.hmm.synth import options_for
from nsa.io.audio import load_audio
from nsa.io.mocap import Motion, write_c3d
from nsa.io.servocsv import write_servo_csv
from nsa.live.choose import choose_model
from nsa.live.drive import play_frames
from nsa.live.pipeline import check_servos
from nsa.live.ports import Gate, ModelBank, Retargeter
from nsa.live.timing import CycleTimer, FrameClock
from nsa.markers import MARKER_NAMES
from nsa.motion.plan import Caps, plan_offline


def synthesize_clip(bank: ModelBank, samples: np.ndarray, classifier: ActionClassifier | None = None,
                    bank_weight: float = 0.0) -> tuple[np.ndarray, dict[str, Any]]:
    """Markers (T, 30, 3) mm for a mono clip at the bank's rate, and what was chosen."""
    A = bank.audio_features(samples)
    choice = choose_model(bank, A, classifier, bank_weight)
    model = choice.model
    if model is None:  # "other", or the bank has no model of the action: best model overall
        model = bank.select(A)[0]
    t0 = time.perf_counter()
    # Offline there is no lag limit, so replay always uses the measured better method, avhmm+.
    markers = bank.synthesizer(model, options_for("avhmm+")).synthesize(A)
    info = {**choice.to_dict(), "model": model, "frames": len(A),
            "synth_s": time.perf_counter() - t0}
    return markers, info


def replay(audio_path: str | Path, bank: ModelBank, retarget: Retargeter, gate: Gate, out_dir: str | Path, *,
           classifier: ActionClassifier | None = None, bank_weight: float = 0.0, paced: bool = True,
           play_audio: Callable[[np.ndarray, int], Any] | None = None,
           frame_clock: FrameClock | None = None, caps: Caps | None = None,
           progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Synthesise ``audio_path`` and play it through ``gate``; returns a JSON-able summary.
    ``caps`` (``gate.servo_names`` order): plan the trajectory within them first."""
    names = check_servos(retarget, gate)
    say = progress or (lambda msg: None)
    with threadpool_limits(limits=1, user_api="blas"):  # small matrices: see nsa.live.pipeline
        audio = load_audio(audio_path, sr=bank.sr)
        say(f"synthesising {audio.duration:.2f} s of {Path(audio_path).name}")
        markers, info = synthesize_clip(bank, audio.samples, classifier, bank_weight)
        q = retarget.markers_to_servos(markers)
        fps = float(bank.fps)
        if caps is not None:
            q = plan_offline(q, caps, 1.0 / fps, start=retarget.neutral_q_)
        out = Path(out_dir)
        servo_csv = write_servo_csv(out / "servos.csv", names, q, fps)
        c3d = write_c3d(out / "markers.c3d", Motion(MARKER_NAMES, markers, fps))
        say(f"{info['action']} ({info['confidence']:.2f}) -> model {info['model']}; playing {len(q)} frames")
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
               "files": {"servos": str(servo_csv), "servos_sent": str(sent_csv), "markers": str(c3d)},
               "gate": gate.stats.as_dict()}
    if timer:
        summary["timer"] = timer.stats()
    return summary
