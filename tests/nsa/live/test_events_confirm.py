"""The detector with ``level_s``: the plain detector's events, announced once the band level confirms
them (issue 9, "a noise-only clip animates nothing"; real_voices.md "Session 29: L").

The plain detector (P) starts events where the front end's floor drops (a babble dip) and on hum
peaks, neither of which is a rise of the band level; the level reader alone (session 28's N) starts
no such event but starts voices late that begin inside one of P's floor-drop events. Confirmed, an
event keeps P's onset and frames, and one the level never confirms is never announced.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from nsa.corpus.channel import babble, noise_gate
from nsa.errors import InputError
from nsa.features import StreamingMfcc, digital_silence, mfcc
from nsa.hmm.takes import features_config
from nsa.live.events import (GATE_HOLD_S, LEVEL_S, MUTE_S, MUTE_SETTLE_S, EventDetector, LevelReader,
                             StreamingLevel, band_level, detect_events)

SR, FPS = 48000, 60
_DB = 10 / np.log(10)
N2 = {"level_s": LEVEL_S}
P = {"level_s": 0.0}
D = {"mute_s": MUTE_S, "gate_hold_s": GATE_HOLD_S, "mute_settle_s": MUTE_SETTLE_S}


def _inputs(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(column 0, band level, digital-silence marks) per frame, as replay computes them."""
    cfg = features_config()
    A = mfcc(x, SR, FPS, config=cfg, raw=True)
    return A[:, 0], band_level(x, SR, FPS, len(A), cfg), digital_silence(x, SR, FPS, len(A), cfg)


def _spans(events: list) -> list[tuple[int, int]]:
    return [(ev.onset, ev.offset) for ev in events]


def _floor_drop(frames: int = 600, step: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """What a babble dip does: column 0 steps up 15 dB at ``step`` (the front end's floor fell) while
    the band level stays where it was (with a little frame-to-frame wobble)."""
    wobble = np.random.default_rng(7).normal(0.0, 0.7, frames)
    column = np.where(np.arange(frames) >= step, 15.0, 0.0) + 3.0 + wobble
    level = -45.0 + wobble
    return column / _DB, level / _DB


def test_an_event_the_level_never_confirms_is_never_announced() -> None:
    """A floor-drop step: the plain detector starts an event (to max_event_s), the band level never
    rises, so nothing is announced, not even its end."""
    column, level = _floor_drop()
    assert _spans(detect_events(column, EventDetector(fps=FPS, **P))) == [(100, 600)]
    det = EventDetector(fps=FPS, **N2)
    assert [det.push(c, False, v) for c, v in zip(column, level)].count(None) == len(column)
    assert not det.in_event and det.active   # (the plain detector's event, unannounced)
    assert detect_events(column, EventDetector(fps=FPS, **N2), level=level) == []


def test_a_voice_inside_an_unconfirmed_event_keeps_the_plain_onset() -> None:
    """The floor drop at frame 100, then a voice at frame 160 (the level rises 20 dB for 1 s): the
    event is announced when the level rises, from the plain detector's onset, and the live preroll
    holds it. The level reader alone starts it a second later, on the voice."""
    column, level = _floor_drop()
    level = level + np.where((np.arange(600) >= 160) & (np.arange(600) < 220), 20.0, 0.0) / _DB
    det = EventDetector(fps=FPS, **N2)
    decided = [k for k, (c, v) in enumerate(zip(column, level)) if det.push(c, False, v) == "onset"]
    assert det.onset_frame == 100 and len(decided) == 1 and 160 <= decided[0] <= 162, decided
    assert decided[0] + 1 - det.onset_frame <= det.lookback
    assert _spans(detect_events(column, EventDetector(fps=FPS, **N2), level=level)) == \
        _spans(detect_events(column, EventDetector(fps=FPS, **P))) == [(100, 600)]
    reader = detect_events(level, LevelReader(LEVEL_S, fps=FPS))
    assert [ev.onset for ev in reader] == [160]


@pytest.mark.parametrize(("take", "plain_s"), [("P06_yawn_17", 0.18), ("P03_laugh_23", 0.02)])
def test_a_take_in_babble_starts_where_the_plain_detector_starts_it(take: str, plain_s: float) -> None:
    """Generated takes (design set: takes 17-24) whose channel adds babble: the plain detector's
    onset is a floor drop before the voice, and the voice comes inside that event; the level reader
    alone starts it 0.45 s / 3.5 s later. Confirmed, the onset is the plain detector's."""
    from nsa.corpus.make import TakeSpec, generate_take

    perf, action, k = take.split("_")
    spec = TakeSpec(int(perf[1:]) - 1, action, int(k), 0, 60, SR, 0.3, 1.5, "world")
    x = generate_take(spec)[0].astype(np.float64)
    column, level, _ = _inputs(x)
    plain = detect_events(column, EventDetector(fps=FPS, **P))
    assert abs(plain[0].onset / FPS - plain_s) < 0.02, plain
    confirmed = detect_events(column, EventDetector(fps=FPS, **N2), level=level)
    assert _spans(confirmed) == _spans(plain)
    reader = detect_events(level, LevelReader(LEVEL_S, fps=FPS))
    assert reader[0].onset / FPS > plain_s + 0.3, reader


def test_a_stream_that_starts_inside_a_sound_is_confirmed(rng, make_bursts) -> None:
    """A clip cut from a laugh (bursts from its first sample, then a quiet room): the plain detector
    finds it after the first gap; the level shows the sound from the first window, so it stands."""
    laugh = make_bursts(rng, n_bursts=6, on_s=0.12, off_s=0.15, level=0.2)
    x = 10 ** (-60 / 20) * rng.standard_normal(len(laugh) + 2 * SR)
    x[:len(laugh)] += laugh
    column, level, _ = _inputs(x)
    plain = detect_events(column, EventDetector(fps=FPS, **P))
    assert len(plain) == 1
    assert _spans(detect_events(column, EventDetector(fps=FPS, **N2), level=level)) == _spans(plain)


def _gated_stretch() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """30 frames of zeros, 20 with sound 26 dB over them, 120 of zeros: a gate at work."""
    silent = np.r_[np.ones(30, bool), np.zeros(20, bool), np.ones(120, bool)]
    column = np.where(silent, 0.0, 26.0) / _DB
    return column, np.full(len(column), -70.0 / _DB), silent


def test_a_gate_cues_event_needs_no_confirmation() -> None:
    """Digital silence on both sides of a short stretch is a gate at work, not a room's floor: the
    mutes' event stands whatever the level says (here it is flat at the pin)."""
    column, level, silent = _gated_stretch()
    plain = detect_events(column, EventDetector(fps=FPS, **P, **D), silent)
    assert _spans(plain) == [(30, 50)]
    assert _spans(detect_events(column, EventDetector(fps=FPS, **N2, **D), silent, level)) == [(30, 50)]
    assert detect_events(column, EventDetector(fps=FPS, **N2), silent, level) == []  # (no mutes: no cue)


def test_mutes_still_work_on_top(rng, make_bursts) -> None:
    """With the mutes: zeros then a -50 dBFS floor start nothing (the plain detector without mutes
    starts one), and a noise-gated voice is one event, on the mutes' onset."""
    x = np.concatenate([np.zeros(SR // 2), 10 ** (-50 / 20) * rng.standard_normal(4 * SR)])
    column, level, silent = _inputs(x)
    assert len(detect_events(column, EventDetector(fps=FPS, **P), silent)) == 1
    assert detect_events(column, EventDetector(fps=FPS, **N2, **D), silent, level) == []
    voice = make_bursts(rng, n_bursts=6, on_s=0.12, off_s=0.15, level=0.05)
    floor = 10 ** (-45 / 20) * rng.standard_normal(int(0.6 * SR) + len(voice) + int(1.5 * SR))
    y = floor.copy()
    y[int(0.6 * SR):int(0.6 * SR) + len(voice)] += voice
    y = noise_gate(y, float(np.sqrt(np.mean(floor ** 2))) * 10 ** (6 / 20), SR)
    y[:SR // 2] = 0.0
    column, level, silent = _inputs(y)
    muted = detect_events(column, EventDetector(fps=FPS, **P, **D), silent)
    assert len(muted) == 1 and abs(muted[0].onset / FPS - 0.6) < 0.1
    assert _spans(detect_events(column, EventDetector(fps=FPS, **N2, **D), silent, level)) == _spans(muted)


def test_the_level_is_required() -> None:
    det = EventDetector(fps=FPS, **N2)
    with pytest.raises(InputError, match="level"):
        det.push(-3.0)
    with pytest.raises(InputError, match="one band level per frame"):
        detect_events(np.zeros(10), EventDetector(fps=FPS, **N2), level=np.zeros(9))


@settings(derandomize=True, max_examples=12, deadline=None)
@given(kind=st.sampled_from(["white", "babble12", "babble8"]), dbfs=st.integers(-60, -30),
       voice=st.booleans(), block=st.sampled_from([160, 256, 1000]), seed=st.integers(0, 2 ** 16))
def test_streaming_equals_batch(kind: str, dbfs: int, voice: bool, block: int, seed: int) -> None:
    """The live path (StreamingMfcc's column, StreamingLevel, pushed block by block) announces the
    events replay finds, on the same frames."""
    print(f"seed {seed}")
    rng = np.random.default_rng(seed)
    n = 5 * SR
    v = babble(n, SR, rng, talkers=int(kind[6:])) if kind.startswith("babble") else rng.standard_normal(n)
    x = v / np.sqrt(np.mean(v ** 2)) * 10 ** (dbfs / 20)
    if voice:
        t = np.arange(SR) / SR
        x[2 * SR:3 * SR] += 10 ** ((dbfs + 15) / 20) * np.sin(2 * np.pi * 300 * t) * (np.sin(2 * np.pi * 3 * t) > 0)
    column, level, _ = _inputs(x)
    batch = detect_events(column, EventDetector(fps=FPS, **N2), level=level)
    cfg = features_config()
    m, lv = StreamingMfcc(SR, FPS, cfg, normalise=False), StreamingLevel(SR, FPS, cfg)
    det = EventDetector(fps=FPS, **N2)
    spans, onset = [], None
    for i in range(0, n, block):
        for a, e in zip(m.push(x[i:i + block]), lv.push(x[i:i + block])):
            change = det.push(float(a[0]), False, float(e))
            if change == "onset":
                onset = det.onset_frame
            elif change == "offset" and det.offset_frame - det.onset_frame >= det.min_event:
                spans.append((onset, det.offset_frame))
    if det.in_event and det.t - det.onset_frame >= det.min_event:
        spans.append((det.onset_frame, det.t))
    assert spans == _spans(batch)


def test_the_live_preroll_holds_a_late_confirmed_event(tiny_bank, tiny_retarget, rig) -> None:
    """Live, an event confirmed a second after its onset gets every frame from its onset (what
    replay classifies), not only the last few."""
    from nsa.cli import build_gate
    from nsa.live.config import LiveConfig
    from nsa.live.pipeline import LivePipeline

    gate, clock = build_gate("mock", rig)
    cfg = LiveConfig.load()
    pipe = LivePipeline(tiny_bank, tiny_retarget, gate, config=LiveConfig.load(detect={**cfg.detect, **N2}),
                        frame_clock=clock)
    column, level = _floor_drop()
    level = level + np.where(np.arange(600) >= 160, 20.0, 0.0) / _DB
    rows = np.random.default_rng(3).normal(size=(600, pipe.mfcc.dim))
    rows[:, 0] = column
    for k, (a, v) in enumerate(zip(rows, level)):
        if pipe._detect(a, False, float(v)) == "onset":
            break
    assert pipe.detector.onset_frame == 100 and k >= 160
    np.testing.assert_array_equal(pipe._event_buf[:pipe._ev_len], rows[100:k + 1])


def test_a_soft_onset_is_announced_at_most_a_frame_after_the_plain_detector() -> None:
    """A 12 dB step lifts the 0.1 s mean over on_db only on its third frame: the level confirms there
    (it need not wait for its own attack, which the plain detector has already checked), one frame
    after the plain detector's decision."""
    e = np.r_[np.full(120, -60.0), np.full(60, -48.0), np.full(120, -60.0)] / _DB
    plain, confirmed = EventDetector(fps=FPS, **P), EventDetector(fps=FPS, **N2)
    p = [k for k, v in enumerate(e) if plain.push(v) == "onset"]
    c = [k for k, v in enumerate(e) if confirmed.push(v, False, v) == "onset"]
    assert p == [121] and c == [122] and confirmed.onset_frame == plain.onset_frame == 120


def test_enroll_finds_events_as_replay_does(tiny_bank, rng) -> None:
    """``nsa enroll`` segments its takes as replay does (``clip_events``): with level_s, a room take
    of babble is quiet (the plain detector calls it 'not quiet'), and a voice cut off by the end
    of the take is still said to be."""
    from nsa.app.enroll import Prompt, analyse_take
    from nsa.live.config import LiveConfig

    x = babble(6 * SR, SR, np.random.default_rng([100, 30]), talkers=12)
    room = (x / np.sqrt(np.mean(x ** 2)) * 10 ** (-30 / 20)).astype(np.float32)
    detect = dict(LiveConfig.load().detect)
    quiet = Prompt("other", "room", "quiet", 1.0)
    assert any("not quiet" in p for p in analyse_take(quiet, room, "mic", tiny_bank, {**detect, **P}).problems)
    assert analyse_take(quiet, room, "mic", tiny_bank, {**detect, **N2}).problems == []
    cut = np.concatenate([rng.normal(0, 1e-3, 24000), 0.3 * rng.standard_normal(24000)]).astype(np.float32)
    res = analyse_take(Prompt("cry", "cry", "cry now", 1.0), cut, "mic", tiny_bank, {**detect, **N2})
    assert res.events and any("cut off" in p for p in res.problems)
