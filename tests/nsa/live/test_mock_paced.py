"""`nsa live --backend mock` paced (a microphone, or --input-file --realtime) moves the mock: the
output thread writes on the wall clock, and a mock gate on a frame clock that only the frame loop
advances (it no longer sends once the output thread does) saw every write at one instant, so its
rate caps held every servo at neutral for the whole run while the events were "animated"
(found timing goal writes at the mock behind a real PortAudio device, bench/bench_mic.py)."""

from __future__ import annotations

import numpy as np

from nsa.live.config import LiveConfig
from nsa.live.pipeline import LivePipeline
from nsa.live.sources import ArraySource

SR = 48000


def test_a_paced_mock_run_moves_the_mock_within_its_limits(tiny_bank, tiny_retarget, rig, corpus_clips) -> None:
    from nsa.cli import build_gate

    gate, clock = build_gate("mock", rig, realtime=True)
    cfg = LiveConfig.load()
    assert cfg.output_hz > 0          # the default: an output thread writes
    pipe = LivePipeline(tiny_bank, tiny_retarget, gate, config=cfg, frame_clock=clock)
    x = corpus_clips["laugh"]
    sig = np.concatenate([np.zeros(SR // 2), x * (0.5 / np.abs(x).max()), np.zeros(SR // 2)]).astype(np.float32)
    res = pipe.run(ArraySource(sig, SR, realtime=True), paced=True)
    assert res.stop_reason == "end of input" and [e["action"] for e in res.events if e["model"]] == ["laugh"]
    mock = gate.backend
    names = rig.servo_names
    q = np.array([[w.targets[n] for n in names] for w in mock.writes])
    neutral = np.array([s.neutral for s in rig.servos])
    assert np.abs(q - neutral).max() > 0.02, "the mock never left neutral"
    lo, hi = np.array([s.min for s in rig.servos]), np.array([s.max for s in rig.servos])
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
    # (speed caps on the wall clock: test_pipeline's shared-instant test)
    moved = np.abs(np.diff(q, axis=0)).max(axis=1) > 0
    assert np.all(np.diff([w.time for w in mock.writes])[moved] > 0), "two different commands at one instant"
    assert not any(mock.torque.values())
