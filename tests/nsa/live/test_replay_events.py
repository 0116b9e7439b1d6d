"""Replay segments a clip into events like the live detector: one event per placed sound, each
with its own action, model, confidence and OOD fraction; silence, a noise floor after digital
silence and stationary noise animate nothing (the face rests at the bank's neutral)."""

from __future__ import annotations

import numpy as np

from nsa.live.pipeline import bank_neutral_face
from nsa.live.replay import synthesize_clip
from nsa.live.streams import mixed_stream

SR = 48000
KEYS = {"start_s", "end_s", "action", "confidence", "animated", "model", "ood_fraction"}


def test_each_placed_sound_is_its_own_event(tiny_bank, corpus_clips, rng) -> None:
    clips = [(a, corpus_clips[a]) for a in ("laugh", "sneeze", "cry", "yawn") if a in corpus_clips]
    sig, placed = mixed_stream(clips, SR, rng, total_s=22.0, speech_fraction=0.0, gap_s=(1.5, 2.5))
    markers, info = synthesize_clip(tiny_bank, sig)
    events = info["events"]
    print([(round(e["start_s"], 2), e["action"], round(e["confidence"], 2)) for e in events],
          [(round(p.start_s, 2), p.label) for p in placed])
    assert len(events) == len(placed)
    for ev, p in zip(events, placed):
        assert KEYS <= set(ev) and ev["animated"] and ev["model"] is not None
        assert abs(ev["start_s"] - p.start_s) < 0.5 and ev["end_s"] > ev["start_s"]
        assert tiny_bank.entries[ev["model"]].action == ev["action"]
        assert 0.0 <= ev["ood_fraction"] <= 1.0
    assert np.mean([ev["action"] == p.label for ev, p in zip(events, placed)]) >= 0.75
    assert info["action"] == events[0]["action"] and info["model"] == events[0]["model"]
    # between events the face rests at the neutral
    neutral = bank_neutral_face(tiny_bank)
    gap = int((events[0]["end_s"] + 0.3) * 60), int((events[1]["start_s"] - 0.1) * 60)
    np.testing.assert_allclose(markers[gap[0]:gap[1]], np.broadcast_to(neutral, markers[gap[0]:gap[1]].shape))


def test_silence_the_silence_edge_and_noise_animate_nothing(tiny_bank, rng) -> None:
    ten_s_silence = np.zeros(10 * SR, dtype=np.float32)
    # digital silence, then a -70 dBFS noise floor: the step itself must not start an event
    edge = np.concatenate([np.zeros(3 * SR), rng.normal(0, 10 ** (-70 / 20), 5 * SR)]).astype(np.float32)
    hum = rng.normal(0, 10 ** (-30 / 20), 10 * SR).astype(np.float32)  # loud stationary noise
    neutral = bank_neutral_face(tiny_bank)
    for name, x in (("silence", ten_s_silence), ("silence edge", edge), ("noise only", hum)):
        markers, info = synthesize_clip(tiny_bank, x)
        print(name, info["events"])
        assert not any(e["animated"] for e in info["events"]), name
        assert info["action"] == "none" and info["model"] is None
        np.testing.assert_allclose(markers, np.broadcast_to(neutral, markers.shape))


def test_the_detector_settings_decide_the_segmentation(tiny_bank, corpus_clips, rng) -> None:
    """A profile's room thresholds reach replay: the same clip gives its events with the default
    thresholds and none when the onset threshold is above anything the clip reaches."""
    clips = [(a, corpus_clips[a]) for a in ("laugh", "yawn") if a in corpus_clips]
    sig, placed = mixed_stream(clips, SR, rng, total_s=10.0, speech_fraction=0.0, gap_s=(1.5, 2.5))
    _, default = synthesize_clip(tiny_bank, sig)
    _, deaf = synthesize_clip(tiny_bank, sig, detect={"on_db": 200.0, "off_db": 100.0})
    print(len(default["events"]), len(deaf["events"]))
    assert len(default["events"]) == len(placed)
    assert deaf["events"] == [] and deaf["action"] == "none"
