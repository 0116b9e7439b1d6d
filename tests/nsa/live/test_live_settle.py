"""The live path keeps revising an event's choice past its first second (config/live.toml
[select] settle_s = 6.0): a long vocalisation is decided on what has been heard of it so far,
not frozen at 1 s (docs/results/live_real_voices.md: the action shown for most of the event on
real voices 40 -> 50 %, first motion unchanged)."""

from __future__ import annotations

import numpy as np

from nsa.live.config import LiveConfig
from nsa.live.pipeline import LivePipeline
from nsa.live.sources import ArraySource

SR = 48000


def test_a_long_event_is_revised_past_its_first_second(tiny_bank, tiny_retarget, rig, make_bursts, rng) -> None:
    from nsa.cli import build_gate

    cfg = LiveConfig.load()
    assert cfg.settle_s > 1.0 + 2 * cfg.revise_s
    audio = np.concatenate([np.zeros(SR // 2, np.float32), make_bursts(rng, 16, 0.16, 0.06),  # ~3.5 s, one event
                            np.zeros(SR, np.float32)])
    gate, clock = build_gate("mock", rig)
    res = LivePipeline(tiny_bank, tiny_retarget, gate, config=cfg, frame_clock=clock).run(ArraySource(audio, SR))
    ev = res.to_json()["events"][0]
    ages = np.array([c["at_s"] - ev["onset_s"] for c in ev["choices"]])
    length = ev["offset_s"] - ev["onset_s"]
    print(f"event {length:.2f} s; choices at {np.round(ages, 2).tolist()}")
    assert length > 2.5, "the burst train must stay one event for this test"
    late = ages[ages > 1.0 + 1e-6]
    assert len(late) >= 4  # revised after the first second ...
    assert late.max() >= min(cfg.settle_s, length) - 2 * cfg.revise_s  # ... until the event (or settle_s) ends
    assert np.allclose(np.diff(ages[ages >= cfg.first_s - 1e-6]), cfg.revise_s, atol=1.5 / 60)  # every revise_s
