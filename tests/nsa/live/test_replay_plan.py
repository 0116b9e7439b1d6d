"""Replay with the trajectory planned within the servo caps: the gate no longer shapes the motion
(no velocity or acceleration clips), the neck moves with the synthesised head, peaks stay on time."""

from __future__ import annotations

import numpy as np

from nsa.io.audio import save_audio
from nsa.io.servocsv import read_servo_csv
from nsa.live.replay import replay
from nsa.motion.plan import Caps

FPS = 60.0


def test_planned_replay_is_not_clipped_by_the_gate_and_moves_the_neck(tiny_bank, tiny_retarget, rig,
                                                                     corpus_clips, tmp_path) -> None:
    from nsa.cli import build_gate

    clip = save_audio(tmp_path / "laugh.wav", corpus_clips["laugh"], 48000)
    runs = {}
    for planned in (False, True):
        gate, clock = build_gate("mock", rig)
        s = replay(clip, tiny_bank, tiny_retarget, gate, tmp_path / f"out{planned}", paced=False,
                   frame_clock=clock, caps=Caps.from_servos(rig.servos) if planned else None)
        q = np.array([[w.targets[n] for n in rig.servo_names] for w in gate.backend.writes])
        runs[planned] = (s, q)
    s, q = runs[True]
    assert s["planned"] and s["stop_reason"] == "end of clip" and s["limit_violations"] == 0
    kinds = s["gate"]["clips_by_kind"]
    assert kinds["velocity"] == 0 and kinds["acceleration"] == 0, kinds
    pitch = q[:, rig.servo_names.index("neck_pitch")]
    assert pitch.min() < -0.02  # a laugh throws the head back, and the neck follows
    lo = np.array([sv.min for sv in rig.servos])
    hi = np.array([sv.max for sv in rig.servos])
    assert ((q >= lo - 1e-9) & (q <= hi + 1e-9)).all()
    # the jaw's peaks keep their timing against the unfiltered targets (the unplanned run's)
    neutral = [sv.neutral for sv in rig.servos]
    raw = read_servo_csv(runs[False][0]["files"]["servos"], rig.servo_names, neutral)[0][
        :, rig.servo_names.index("jaw")]
    jaw = q[:, rig.servo_names.index("jaw")]
    a, b = jaw - jaw.mean(), raw - raw.mean()
    lags = range(-5, 6)
    xc = [np.dot(a[max(0, k):len(a) + min(0, k)], b[max(0, -k):len(b) - max(0, k)]) for k in lags]
    assert abs(list(lags)[int(np.argmax(xc))]) <= 1
