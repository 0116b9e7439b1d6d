"""The event detector after digital silence (issue 9 item 6 at every floor level).

The front end pins its floor at -70 dBFS while digital zeros lie in its window, so a noise floor
above that reads tens of dB right after a mute; the plain detector (``mute_s = 0``) starts an
event on it. With mutes (``mute_s``, ``gate_hold_s``) no stationary floor starts one at any level,
a noise-gated voice still does, and without digital silence nothing changes.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from nsa.corpus.channel import babble, noise_gate
from nsa.errors import InputError
from nsa.features import StreamingMfcc, digital_silence, mfcc
from nsa.hmm.takes import features_config
from nsa.live.events import GATE_HOLD_S, MUTE_S, MUTE_SETTLE_S, EventDetector, detect_events

SR, FPS = 48000, 60
D = {"mute_s": MUTE_S, "gate_hold_s": GATE_HOLD_S, "mute_settle_s": MUTE_SETTLE_S}
V2 = {"mute_s": 0.0}


def _floor(kind: str, seconds: float, dbfs: float, rng: np.random.Generator) -> np.ndarray:
    """Stationary noise at ``dbfs`` RMS, quantised to int16 as a WAV holds it."""
    n = int(seconds * SR)
    if kind == "white":
        v = rng.standard_normal(n)
    elif kind == "pink":
        X = np.fft.rfft(rng.standard_normal(n))
        X[1:] /= np.sqrt(np.fft.rfftfreq(n, 1.0 / SR)[1:])
        X[0] = 0.0
        v = np.fft.irfft(X, n)
    elif kind == "babble":
        v = babble(n, SR, rng, talkers=12)
    else:  # mains hum: 50 Hz and three harmonics, a little white noise
        t = np.arange(n) / SR
        v = sum(np.sin(2 * np.pi * 50.0 * (k + 1) * t + rng.uniform(0, 6.3)) / (k + 1) for k in range(4))
        v = v / np.std(v) + 0.03 * rng.standard_normal(n)
    v = v / np.sqrt(np.mean(v ** 2)) * 10 ** (dbfs / 20)
    return np.clip(np.round(v * 32767.0), -32768, 32767) / 32767.0


def _batch(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cfg = features_config()
    A = mfcc(x, SR, FPS, config=cfg, raw=True)
    return A[:, 0], digital_silence(x, SR, FPS, len(A), cfg)


def _streamed(x: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray]:
    m = StreamingMfcc(SR, FPS, features_config(), normalise=False)
    cols, marks = [], []
    for i in range(0, len(x), block):
        cols.append(m.push(x[i:i + block])[:, 0])
        marks.append(m.silent)
    cols.append(m.flush()[:, 0])
    marks.append(m.silent)
    return np.concatenate(cols), np.concatenate(marks)


def _events(x: np.ndarray, **extra: float) -> list:
    e, s = _batch(x)
    return detect_events(e, EventDetector(fps=FPS, **extra), s)


def test_the_plain_detector_starts_an_event_on_a_floor_above_the_pin(rng) -> None:
    """Why mutes exist: zeros, then white noise at -50 dBFS (13.8 dB over the -70 dBFS pin)."""
    x = np.concatenate([np.zeros(SR // 2), _floor("white", 4.0, -50.0, rng)])
    assert len(_events(x, **V2)) == 1
    assert _events(x, **D) == []


@settings(derandomize=True, max_examples=40, deadline=None)
@given(kind=st.sampled_from(["white", "pink"]), dbfs=st.integers(-90, -30),
       zeros_s=st.floats(0.08, 1.5), mid_stream=st.booleans(), block=st.sampled_from([160, 256, 1000]),
       seed=st.integers(0, 2 ** 16))
def test_no_floor_after_digital_silence_starts_an_event(kind: str, dbfs: int, zeros_s: float, mid_stream: bool,
                                                         block: int, seed: int) -> None:
    """Zeros -> a stationary floor, or floor -> zeros -> floor (an app's mute), at any level a room
    gives: no event, batch or streaming; the streamed marks and energy are the batch ones. (Babble
    and hum: the next test.)"""
    rng = np.random.default_rng(seed)
    print(f"seed {seed}")
    z = np.zeros(int(zeros_s * SR))
    parts = [_floor(kind, 1.5, dbfs, rng), z] if mid_stream else [z]
    x = np.concatenate(parts + [_floor(kind, 3.0, dbfs, rng)])
    e, s = _batch(x)
    es, ss = _streamed(x, block)
    np.testing.assert_array_equal(ss, s)
    np.testing.assert_allclose(es, e, rtol=0, atol=1e-9)  # (BLAS rounding of other batch sizes)
    assert s.sum() >= int(zeros_s * FPS) - 1
    assert detect_events(e, EventDetector(fps=FPS, **D), s) == []
    det = EventDetector(fps=FPS, **D)
    assert [det.push(a, bool(b)) for a, b in zip(es, ss)].count("onset") == 0


@settings(derandomize=True, max_examples=30, deadline=None)
@given(kind=st.sampled_from(["babble", "hum"]), dbfs=st.integers(-70, -30), seed=st.integers(0, 2 ** 16),
       mutes=st.booleans())
def test_babble_and_hum_start_no_event_even_without_digital_silence(kind: str, dbfs: int, seed: int,
                                                                    mutes: bool) -> None:
    """12-talker babble and 50 Hz hum with no digital silence at all: the plain detector starts events
    on them (babble's dips drop the front end's floor; hum swings 15 dB frame to frame), which no mute
    rule can change; with the band level confirming (the shipped ``[detect] level_s``) none is
    announced, with or without the mutes (real_voices.md, Session 29: L)."""
    from nsa.live.config import LiveConfig
    from nsa.live.events import band_level

    print(f"seed {seed}")
    x = _floor(kind, 6.0, float(dbfs), np.random.default_rng(seed))
    detect = dict(LiveConfig.load().detect)
    assert detect.get("level_s", 0.0) > 0, "the shipped detector confirms its events on the band level"
    e, s = _batch(x)
    level = band_level(x, SR, FPS, len(e), features_config())
    assert detect_events(e, EventDetector(fps=FPS, **{**detect, **(D if mutes else V2)}), s, level) == []


def test_a_noise_gated_voice_is_still_one_event_on_time(rng, make_bursts) -> None:
    """A voice whose gaps are digital zeros (a phone's noise suppression): its own floor after the
    mute, so the gate cue finds it: one event, onset within 0.1 s of the voice."""
    voice = make_bursts(rng, n_bursts=6, on_s=0.12, off_s=0.15, level=0.05)
    floor = _floor("white", 0.6 + len(voice) / SR + 1.5, -45.0, rng)
    x = floor.copy()
    x[int(0.6 * SR):int(0.6 * SR) + len(voice)] += voice
    x = noise_gate(x, float(np.sqrt(np.mean(floor ** 2))) * 10 ** (6 / 20), SR)
    x[:int(0.5 * SR)] = 0.0
    assert np.mean(x == 0) > 0.4
    events = _events(x, **D)
    assert len(events) == 1, events
    assert abs(events[0].onset / FPS - 0.6) < 0.1
    plain = _events(x, **V2)
    assert len(plain) == 1 and abs(plain[0].onset - events[0].onset) <= 6


def _stretch_after_a_mute(*levels_db: tuple[float, int]) -> tuple[np.ndarray, np.ndarray]:
    """30 frames of zeros, then (dB, frames) pieces with sound, then 120 frames of zeros."""
    e = np.concatenate([np.zeros(30)] + [np.full(n, db) for db, n in levels_db] + [np.zeros(120)])
    s = np.concatenate([np.ones(30, bool), np.zeros(sum(n for _, n in levels_db), bool), np.ones(120, bool)])
    return e / (10 / np.log(10)), s


def _on_stretch(*levels_db: tuple[float, int]) -> list:
    e, s = _stretch_after_a_mute(*levels_db)
    return detect_events(e, EventDetector(fps=FPS, **D), s)


def test_a_gated_stretch_longer_than_the_hold_is_a_floor() -> None:
    """The gate cue needs the stretch back in a mute within gate_hold_s: an unmuted floor that
    is muted again later is no event; the same stretch short enough is one, from its first frame."""
    hold = int(round(GATE_HOLD_S * FPS))
    for length, want in ((hold + 1, 0), (hold, 1), (12, 1)):
        events = _on_stretch((30.0, length))
        assert len(events) == want, (length, events)
        if want:
            assert events[0].onset == 30 and events[0].offset == 30 + length


def test_a_sound_that_rises_soon_after_a_mute_starts_where_it_started() -> None:
    """A gated sneeze: a quieter inhale (its own floor after the mute) then the loud part, with no
    mute between: one event from the inhale, as the plain detector reads it. The same rise after an
    unmuted floor longer than gate_hold_s is an onset at the rise."""
    det = EventDetector(fps=FPS, **D)
    early = det.settle + 5
    events = _on_stretch((20.0, early), (40.0, 30))
    assert [(ev.onset, ev.offset) for ev in events] == [(30, 30 + early + 30)]
    late = det.gate_hold + 20
    events = _on_stretch((20.0, late), (40.0, 30))
    assert [(ev.onset, ev.offset) for ev in events] == [(30 + late, 30 + late + 30)]


def test_the_first_frames_after_a_mute_only_learn_the_floor() -> None:
    """The first frame after a zero run still holds a few zeros and reads low: as the only floor
    it would make the steady noise after it an event; the settle frames learn the floor first."""
    e, s = _stretch_after_a_mute((6.0, 1), *[(db, 1) for db in [15.0, 16.0] * 150])
    assert detect_events(e, EventDetector(fps=FPS, **D), s) == []
    assert len(detect_events(e, EventDetector(fps=FPS, **{**D, "mute_settle_s": 0.0}), s)) == 1


@settings(derandomize=True, max_examples=30, deadline=None)
@given(start=st.integers(0, SR), sr=st.sampled_from([48000, 16000]))
def test_a_20ms_dropout_is_never_a_mute(start: int, sr: int) -> None:
    """Packet loss / a USB underrun: 20 ms of zeros inside a floor marks fewer frames than a mute
    (wherever it falls, at 48 kHz or 16 kHz resampled to 48 kHz); 80 ms always makes one."""
    from nsa.io.audio import resample

    rng = np.random.default_rng(start)
    det = EventDetector(fps=FPS, **D)
    for gap_s, is_mute in ((0.02, False), (0.08, True)):
        x = _floor("white", 2.0, -40.0, rng)
        x = resample(x, SR, sr) if sr != SR else x
        a = int(0.5 * sr) + start * sr // SR
        x[a:a + int(gap_s * sr)] = 0.0
        x = np.asarray(resample(x, sr, SR) if sr != SR else x, dtype=np.float64)
        s = digital_silence(x, SR, FPS, config=features_config())
        runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], s.astype(int), [0]]))))[::2]
        assert (runs.max() >= det.mute) == is_mute, (gap_s, runs)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(e=st.lists(st.floats(-5.0, 80.0), min_size=1, max_size=400), on=st.floats(5.0, 15.0),
       hang=st.floats(0.05, 1.5), hold=st.floats(0.0, 2.0), mute=st.floats(0.01, 0.5))
def test_without_digital_silence_every_decision_is_the_plain_detectors(e: list[float], on: float, hang: float,
                                                                        hold: float, mute: float) -> None:
    """(Rule (g).) No frame of digital silence: the same returns, onsets and offsets as mute_s = 0."""
    plain = EventDetector(fps=FPS, on_db=on, off_db=on / 2, hangover_s=hang, mute_s=0.0)
    muted = EventDetector(fps=FPS, on_db=on, off_db=on / 2, hangover_s=hang, mute_s=mute, gate_hold_s=hold)
    for x in np.asarray(e) / (10 / np.log(10)):
        assert plain.push(x) == muted.push(x, False)
        assert (plain.onset_frame, plain.offset_frame, plain.floor_db) == \
            (muted.onset_frame, muted.offset_frame, muted.floor_db)


def test_a_gate_event_holds_the_frames_that_led_to_it(tiny_bank, tiny_retarget, rig) -> None:
    """The live pipeline decides a gated stretch's onset a mute after it: its preroll holds the
    whole stretch, so the event's frames are replay's (the classifier sees the same audio)."""
    from nsa.cli import build_gate
    from nsa.live.config import LiveConfig
    from nsa.live.pipeline import LivePipeline

    gate, clock = build_gate("mock", rig)
    cfg = LiveConfig.load()
    # (the plain detector's mutes, named: with [detect] level_s the preroll holds a whole event instead,
    # test_events_confirm.py)
    pipe = LivePipeline(tiny_bank, tiny_retarget, gate,
                        config=LiveConfig.load(detect={**cfg.detect, **D, "level_s": 0.0}), frame_clock=clock)
    assert pipe.detector.lookback == pipe.detector.gate_hold + max(pipe.detector.mute, pipe.detector.attack)
    hold = pipe.detector.gate_hold
    rows = np.random.default_rng(3).normal(size=(40 + hold + 20, pipe.mfcc.dim))
    rows[:40, 0] = 0.0
    rows[40:40 + hold, 0] = 6.0          # 26 dB over the zeros
    rows[40 + hold:, 0] = 0.0
    silent = np.r_[np.ones(40, bool), np.zeros(hold, bool), np.ones(20, bool)]
    for k, (a, z) in enumerate(zip(rows, silent)):
        if pipe._detect(a, bool(z)) == "onset":
            break
    assert pipe.detector.onset_frame == 40
    assert k == 40 + hold + pipe.detector.mute - 1
    np.testing.assert_array_equal(pipe._event_buf[:pipe._ev_len], rows[40:k + 1])


def test_live_and_replay_agree_after_digital_silence(tiny_bank, tiny_retarget, rig, rng) -> None:
    """The live pipeline feeds its front end's marks to the detector: zeros then a -50 dBFS floor
    start no event with the mutes on (the plain detector starts one), as in replay."""
    from nsa.cli import build_gate
    from nsa.live.config import LiveConfig
    from nsa.live.pipeline import LivePipeline
    from nsa.live.replay import synthesize_clip
    from nsa.live.sources import ArraySource

    x = np.concatenate([np.zeros(SR // 2), _floor("white", 3.0, -50.0, rng)]).astype(np.float32)
    for extra, want in ((D, 0), (V2, 1)):
        detect = {**LiveConfig.load().detect, **extra}
        gate, clock = build_gate("mock", rig)
        pipe = LivePipeline(tiny_bank, tiny_retarget, gate, config=LiveConfig.load(detect=detect), frame_clock=clock)
        res = pipe.run(ArraySource(x, SR))
        _, info = synthesize_clip(tiny_bank, x, detect=detect)
        assert len(res.events) == len(info["events"]) == want, (extra, res.events, info["events"])


def test_no_feature_value_depends_on_the_marks(rng, monkeypatch) -> None:
    """The marks feed the detector only: under the shipped front end, features with the mark
    function replaced by random marks are bit for bit the same, batch and streaming."""
    import nsa.features as features

    x = np.concatenate([np.zeros(SR // 3), _floor("pink", 1.0, -50.0, rng), np.zeros(SR // 5),
                        _floor("white", 1.0, -40.0, rng)])
    cfg = features_config()
    before = mfcc(x, SR, FPS, config=cfg, raw=True)
    streamed_before = _streamed(x, 256)
    monkeypatch.setattr(features, "_holds_digital_silence",
                        lambda frames, run: np.random.default_rng(len(frames)).random(len(frames)) < 0.5)
    np.testing.assert_array_equal(mfcc(x, SR, FPS, config=cfg, raw=True), before)
    after = _streamed(x, 256)
    np.testing.assert_array_equal(after[0], streamed_before[0])
    assert not np.array_equal(after[1], streamed_before[1])  # the stub did reach the marks


def test_marks_of_the_wrong_length_and_bad_settings_are_one_line_errors() -> None:
    with pytest.raises(InputError, match="one digital-silence mark per frame"):
        detect_events(np.zeros(10), EventDetector(), np.zeros(9, bool))
    with pytest.raises(InputError, match="mute_s >= 0"):
        EventDetector(mute_s=-1.0)


def test_live_toml_takes_the_mute_settings(tmp_path) -> None:
    from nsa.live.config import LIVE_CONFIG, LiveConfig

    text = LIVE_CONFIG.read_text()
    p = tmp_path / "live.toml"
    p.write_text(text.replace("[detect]\n", "[detect]\nmute_s = 0.1\ngate_hold_s = 0.4\n", 1))
    cfg = LiveConfig.load(p)
    assert cfg.detect["mute_s"] == 0.1 and cfg.detect["gate_hold_s"] == 0.4
    p.write_text(text.replace("[detect]\n", "[detect]\nmute_s = -0.1\n", 1))
    with pytest.raises(InputError, match="mute_s"):
        LiveConfig.load(p)
