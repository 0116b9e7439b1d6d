"""Event detection (hysteresis, onset error) on synthetic streams and corpus clips."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from nsa.errors import InputError
from nsa.features import mfcc
from nsa.live.events import EventDetector, detect_events
from nsa.live.streams import match_events, mixed_stream

SR, FPS = 48000, 60


def _energy(x: np.ndarray) -> np.ndarray:
    return mfcc(x, SR, FPS)[:, 0]


def _in_noise(rng: np.random.Generator, x: np.ndarray, lead_s: float, tail_s: float) -> np.ndarray:
    sig = rng.normal(0, 1e-3, int((lead_s + tail_s) * SR) + len(x)).astype(np.float32)
    a = int(lead_s * SR)
    sig[a:a + len(x)] += x
    return sig


def test_one_event_per_laugh_and_onset_error(rng, make_bursts) -> None:
    """Eight 'ha' bursts with 150 ms gaps: one event with hysteresis, many without."""
    laugh = make_bursts(rng, n_bursts=8, on_s=0.1, off_s=0.15)
    sig = _in_noise(rng, laugh, 1.0, 2.0)
    e = _energy(sig)
    events = detect_events(e, EventDetector(fps=FPS))
    assert len(events) == 1, events
    onset_s = events[0].onset / FPS
    assert abs(onset_s - 1.0) < 0.05, f"onset {onset_s:.3f} s, true 1.000 s"
    end_true = 1.0 + len(laugh) / SR - 0.15
    assert abs(events[0].offset / FPS - end_true) < 0.1
    # Without the hangover (an event ends at the first quiet frame) the same laugh splits.
    chatty = detect_events(e, EventDetector(fps=FPS, hangover_s=0.01, min_event_s=0.02))
    assert len(chatty) >= 6


@settings(derandomize=True, max_examples=12, deadline=None)
@given(gap=st.floats(0.05, 0.6), n=st.integers(2, 8), lead=st.floats(0.5, 1.5))
def test_bursts_closer_than_the_hangover_merge(make_bursts, gap: float, n: int, lead: float) -> None:
    """Any gap shorter than the hangover (1 s) keeps the bursts one event, onset on time."""
    rng = np.random.default_rng(7)
    sig = _in_noise(rng, make_bursts(rng, n, 0.1, gap), lead, 1.5)
    events = detect_events(_energy(sig))
    assert len(events) == 1
    assert abs(events[0].onset / FPS - lead) < 0.05


def test_silence_gives_no_event(rng) -> None:
    sig = rng.normal(0, 1e-3, 5 * SR).astype(np.float32)
    assert detect_events(_energy(sig)) == []


def test_two_clips_apart_are_two_events(rng, make_bursts) -> None:
    a = make_bursts(rng, 4, 0.1, 0.15)
    sig = np.concatenate([_in_noise(rng, a, 1.0, 0.0), _in_noise(rng, a, 2.5, 1.5)])
    events = detect_events(_energy(sig))
    assert len(events) == 2
    true = [1.0, 1.0 + len(a) / SR + 2.5]
    assert np.allclose([ev.onset / FPS for ev in events], true, atol=0.05)


def test_detector_options_checked() -> None:
    with pytest.raises(InputError, match="on_db > off_db"):
        EventDetector(on_db=5, off_db=6)


def test_corpus_clips_in_a_stream_are_found(rng, corpus_clips) -> None:
    """Corpus laughs and sneezes mixed with babble and silence: every clip detected, onset
    error small, and the soak scorer counts what it should."""
    clips = [("laugh", corpus_clips["laugh"]), ("sneeze", corpus_clips["sneeze"])]
    sig, placed = mixed_stream(clips, SR, rng, total_s=40.0, speech_fraction=0.3)
    events = detect_events(_energy(sig))
    score = match_events(placed, [e.onset / FPS for e in events], [e.offset / FPS for e in events])
    print("[stream]", json.dumps(score))
    for lab in ("laugh", "sneeze"):
        d = score["per_label"].get(lab)
        if d:
            assert d["detected"] == d["placed"], score
    assert score["onset_error_ms"]["median"] < 60.0, score
