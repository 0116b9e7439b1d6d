"""Replay a recorded clip: offline synthesis, then playback on a backend in sync with the audio.

Offline (the whole clip is known): the clip's MFCCs choose the action and the bank model
(``nsa.detect.choose_model``), the two-level Viterbi synthesises markers, the retarget maps them
to servo angles. The trajectory is written (servo CSV in radians with a header of servo names,
markers as C3D) before anything moves, then played through the safety gate at the frame rate,
optionally with the audio (``play_audio`` is started at frame 0). A core module: the gate, the
retarget and the audio player are passed in.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from nsa.detect import ActionClassifier, choose_model
from nsa.io.audio import load_audio
from nsa.io.mocap import Motion, write_c3d
from nsa.live.pipeline import FrameClock, write_servo_csv
from nsa.live.timing import CycleTimer
from nsa.markers import MARKER_NAMES


def synthesize_clip(bank: Any, samples: np.ndarray, classifier: ActionClassifier | None = None,
                    bank_weight: float = 0.0) -> tuple[np.ndarray, dict[str, Any]]:
    """Markers (T, 30, 3) mm for a mono clip at the bank's rate, and what was chosen."""
    A = bank.audio_features(samples)
    choice = choose_model(bank, A, classifier, bank_weight)
    model = choice.model
    if model is None:  # "other", or the bank has no model of the action: best model overall
        model = bank.select(A)[0]
    t0 = time.perf_counter()
    # Offline there is no lag limit, so replay always uses the measured better method, avhmm+.
    from nsa.hmm.synth import plus_options

    markers = bank.synthesizer(model, plus_options()).synthesize(A)
    info = {**choice.to_dict(), "model": model, "frames": len(A),
            "synth_s": time.perf_counter() - t0}
    return markers, info


def replay(audio_path: str | Path, bank: Any, retarget: Any, gate: Any, out_dir: str | Path, *,
           classifier: ActionClassifier | None = None, bank_weight: float = 0.0, paced: bool = True,
           play_audio: Callable[[np.ndarray, int], Any] | None = None,
           frame_clock: FrameClock | None = None,
           progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Synthesise ``audio_path`` and play it through ``gate``; returns a JSON-able summary."""
    with threadpool_limits(limits=1, user_api="blas"):  # small matrices: see nsa.live.pipeline
        return _replay(audio_path, bank, retarget, gate, out_dir, classifier, bank_weight, paced,
                       play_audio, frame_clock, progress)


def _replay(audio_path: str | Path, bank: Any, retarget: Any, gate: Any, out_dir: str | Path,
            classifier: ActionClassifier | None, bank_weight: float, paced: bool,
            play_audio: Callable[[np.ndarray, int], Any] | None, frame_clock: FrameClock | None,
            progress: Callable[[str], None] | None) -> dict[str, Any]:
    say = progress or (lambda msg: None)
    audio = load_audio(audio_path, sr=bank.sr)
    say(f"synthesising {audio.duration:.2f} s of {Path(audio_path).name}")
    markers, info = synthesize_clip(bank, audio.samples, classifier, bank_weight)
    q = retarget.markers_to_servos(markers)
    names = tuple(retarget.servo_names)
    fps = float(bank.fps)
    out = Path(out_dir)
    t = np.arange(len(q)) / fps
    servo_csv = write_servo_csv(out / "servos.csv", names, np.column_stack([t, q]))
    c3d = write_c3d(out / "markers.c3d", Motion(MARKER_NAMES, markers, fps))
    say(f"{info['action']} ({info['confidence']:.2f}) -> model {info['model']}; playing {len(q)} frames")

    sent = np.full_like(q, np.nan)
    reason = "end of clip"
    timer = CycleTimer(1.0 / fps) if paced else None
    t0 = time.perf_counter()
    n_done = 0
    with gate:
        if play_audio is not None:
            play_audio(audio.samples, audio.sr)
        if timer:
            timer.start()
        try:
            for k in range(len(q)):
                s = gate.send(dict(zip(names, q[k].tolist())))
                gate.tick()
                sent[k] = [s.get(n, np.nan) for n in names]
                n_done = k + 1
                if frame_clock is not None:
                    frame_clock.advance()
                if getattr(gate, "fault", None) is not None:
                    reason = f"backend fault: {gate.fault.message}"
                    break
                if timer:
                    timer.wait()
        except KeyboardInterrupt:
            reason = "interrupted"
    wall = time.perf_counter() - t0
    sent_csv = write_servo_csv(out / "servos_sent.csv", names, np.column_stack([t[:n_done], sent[:n_done]]))
    lo, hi = retarget.limits_[:, 0], retarget.limits_[:, 1]
    done = sent[:n_done]
    ok = np.isfinite(done).all(axis=1)
    violations = int(np.sum((done[ok] < lo - 1e-9) | (done[ok] > hi + 1e-9)))
    gstats = getattr(gate, "stats", None)
    summary = {"audio": str(audio_path), "duration_s": audio.duration, **info,
               "frames_played": n_done, "stop_reason": reason, "wall_s": wall,
               "limit_violations": violations,
               "max_abs_sent_minus_target_rad": float(np.nanmax(np.abs(done - q[:n_done]))) if n_done else 0.0,
               "files": {"servos": str(servo_csv), "servos_sent": str(sent_csv), "markers": str(c3d)},
               "gate": gstats.as_dict() if hasattr(gstats, "as_dict") else None}
    if timer:
        summary["timer"] = timer.stats()
    return summary
