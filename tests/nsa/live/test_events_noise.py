"""The event detector on a room's noise (issue 9: "a noise-only clip animates nothing").

The plain detector reads the features' column 0 frame by frame: 50 Hz hum seen through one-hop
frames at 60 fps swings in a 6-frame cycle, and the column is the level over the front end's 4 s
minimum, which one deep dip of babble drops by 10-20 dB (the column steps up for 4 s). The level
reader (``LevelReader``) reads the band level as a power mean over whole mains periods: hum reads
flat, a dip of babble moves no floor, and a loud onset is decided on the plain detector's frame.
With ``level_s`` the detector's events are the plain detector's, announced only once the level
reader confirms them (test_events_confirm.py).
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from nsa.corpus.channel import babble
from nsa.errors import InputError
from nsa.features import mfcc
from nsa.hmm.takes import features_config
from nsa.live.events import LEVEL_S, EventDetector, LevelReader, StreamingLevel, band_level, detect_events

SR, FPS = 48000, 60
_DB = 10 / np.log(10)
N = {"level_s": LEVEL_S}  # the plain detector's events, confirmed by the band level (N2)
P = {"level_s": 0.0}   # the plain detector, named (not the class default)


def _reader(**extra: float) -> LevelReader:
    """The level reader alone (session 28's N): what confirms N's events."""
    return LevelReader(LEVEL_S, fps=FPS, **extra)


def _noise(kind: str, seconds: float, dbfs: float, rng: np.random.Generator) -> np.ndarray:
    """A room's background at ``dbfs`` RMS, quantised to int16 as a WAV holds it."""
    n = int(seconds * SR)
    if kind.startswith("babble"):
        v = babble(n, SR, rng, talkers=int(kind[6:]))
    elif kind == "brown":
        X = np.fft.rfft(rng.standard_normal(n))
        X[1:] /= np.fft.rfftfreq(n, 1.0 / SR)[1:]
        X[0] = 0.0
        v = np.fft.irfft(X, n)
    elif kind.startswith("hum"):  # mains and three harmonics, random phases, a little hiss
        t = np.arange(n) / SR
        f0 = float(kind[3:])
        v = sum(np.sin(2 * np.pi * f0 * (k + 1) * t + rng.uniform(0, 2 * np.pi)) / (k + 1) for k in range(4))
        v = v / np.std(v) + 0.03 * rng.standard_normal(n)
    else:
        v = rng.standard_normal(n)
    v = v / np.sqrt(np.mean(v ** 2)) * 10 ** (dbfs / 20)
    return np.clip(np.round(v * 32767.0), -32768, 32767) / 32767.0


def _events(x: np.ndarray, **extra: float) -> list:
    """Events as replay finds them: column 0, and the band level when it confirms."""
    det = EventDetector(fps=FPS, **extra)
    cfg = features_config()
    A = mfcc(x, SR, FPS, config=cfg, raw=True)
    return detect_events(A[:, 0], det, level=band_level(x, SR, FPS, len(A), cfg) if det.reads_level else None)


def _reader_events(x: np.ndarray) -> list:
    """The level reader's own events on the band level."""
    cfg = features_config()
    return detect_events(band_level(x, SR, FPS, len(mfcc(x, SR, FPS, config=cfg, raw=True)), cfg), _reader())


def _cycle(db: list[float], frames: int) -> np.ndarray:
    """A repeating per-frame dB pattern as natural-log energies."""
    return np.resize(np.asarray(db, dtype=float), frames) / _DB


def test_a_hum_cycle_seen_at_60fps_reads_one_level() -> None:
    """A 6-frame cycle with a 15 dB swing (50 Hz hum through 60 fps frames): the plain detector
    starts an event on its peaks, the power mean over 0.1 s reads one value and starts none, from
    the stream's first frame (its first frames are a prefix of the cycle: they only learn)."""
    hum = _cycle([-65.0, -57.7, -50.0, -51.0, -59.8, -64.4], 600)
    assert len(detect_events(hum, EventDetector(fps=FPS, **P))) >= 1
    # (starting anywhere in the cycle; the level confirms none of the plain detector's events)
    for k in range(6):
        assert detect_events(np.roll(hum, k), _reader()) == []
        assert detect_events(np.roll(hum, k), EventDetector(fps=FPS, **N), level=np.roll(hum, k)) == []


def test_a_loud_onset_is_decided_on_the_plain_detectors_frame() -> None:
    """No look-ahead: a 30 dB step lifts the 0.1 s mean over the threshold on its first frame, so
    the decision and the onset are the plain detector's."""
    e = np.r_[np.full(120, -60.0), np.full(60, -30.0), np.full(120, -60.0)] / _DB
    for det in (EventDetector(fps=FPS, **P), _reader(), EventDetector(fps=FPS, **N)):
        decided = [k for k, v in enumerate(e) if det.push(v, False, v) == "onset"]
        assert decided == [121] and det.onset_frame == 120, (det, decided, det.onset_frame)


def test_a_softer_onset_starts_on_its_first_unsmoothed_frame() -> None:
    """A 12 dB step lifts the mean over on_db (8) only a few frames in: the onset is still the
    step's frame, read on the unsmoothed level (the live preroll holds those frames)."""
    e = np.r_[np.full(120, -60.0), np.full(60, -48.0), np.full(120, -60.0)] / _DB
    det = _reader()
    decided = [k for k, v in enumerate(e) if det.push(v) == "onset"]
    assert len(decided) == 1 and decided[0] > 121
    assert det.onset_frame == 120
    assert decided[0] + 1 - det.onset_frame <= det.lookback
    assert [(ev.onset, ev.offset) for ev in detect_events(e, _reader())] == [(120, 180)]


def test_a_blip_before_a_rise_is_not_its_onset() -> None:
    """The onset goes back only through frames that stayed over the floor: a lone loud frame a
    few frames before a sound, with quiet between, is not where the sound started."""
    e = np.full(300, -60.0)
    e[116] = -40.0
    e[119] = -58.0
    e[120:180] = -48.0
    events = detect_events(e / _DB, _reader())
    assert [ev.onset for ev in events] == [120]


def test_a_stream_that_starts_inside_a_sound_starts_an_event_at_frame_0() -> None:
    """A clip cut from the middle of a sound has no quiet before it: once the floor seen since
    lies on_db under the stream's first window, the event is from frame 0 to where the sound
    fell (the plain detector, whose floor starts at the sound, finds none)."""
    e = np.r_[np.full(40, -30.0), np.full(200, -60.0)] / _DB
    assert detect_events(e, EventDetector(fps=FPS, **P)) == []
    events = detect_events(e, _reader())
    assert [(ev.onset, ev.offset) for ev in events] == [(0, 40)]


def test_digital_silence_is_not_the_quiet_after_a_sound(rng) -> None:
    """Noise, an app's mute (digital zeros), noise: the zeros read at the -70 dBFS pin, under the
    noise by more than on_db, but they say nothing of how the stream began: with the mutes' marks
    no event from frame 0 (and, with the mutes on, none at all)."""
    from nsa.features import digital_silence
    from nsa.live.events import GATE_HOLD_S, MUTE_S, MUTE_SETTLE_S

    x = np.concatenate([_noise("white", 1.5, -40.0, rng), np.zeros(SR // 2), _noise("white", 3.0, -40.0, rng)])
    cfg = features_config()
    n = len(mfcc(x, SR, FPS, config=cfg, raw=True))
    level, silent = band_level(x, SR, FPS, n, cfg), digital_silence(x, SR, FPS, n, cfg)
    mutes = {"mute_s": MUTE_S, "gate_hold_s": GATE_HOLD_S, "mute_settle_s": MUTE_SETTLE_S}
    assert detect_events(level, _reader(**mutes), silent) == []
    assert all(ev.onset > 0 for ev in detect_events(level, _reader(), silent))


def test_clicks_are_no_onset() -> None:
    """The attack holds on the unsmoothed level: a knock and its rebound, two lone loud frames
    two frames apart, lift the 0.1 s mean for longer than the attack, but no frame of sound lasts
    it (the plain detector needs two loud frames in a row too)."""
    e = np.full(300, -60.0)
    e[[116, 118]] = -40.0
    for det in (EventDetector(fps=FPS, **P), _reader()):
        assert [det.push(v) for v in e / _DB].count("onset") == 0, det


@pytest.mark.parametrize(("kind", "dbfs", "seed"), [("hum50", -50.0, 101), ("hum50", -30.0, 102),
                                                    ("babble8", -40.0, 101), ("babble8", -50.0, 103),
                                                    ("babble12", -30.0, 100), ("babble12", -50.0, 103)])
def test_hum_and_babble_start_no_event_on_the_level(kind: str, dbfs: float, seed: int) -> None:
    """Cases the plain detector starts an event on (hum from a trough at the stream's start;
    babble whose deep dip drops the front end's floor): none on the band level, so none confirmed.
    (Seeds 100-103 at -50/-40/-30 dBFS: the plain detector starts one on 29 of 36 clips of these kinds.)"""
    x = _noise(kind, 10.0, dbfs, np.random.default_rng([seed, int(-dbfs)]))
    assert len(_events(x, **P)) >= 1, "the plain detector no longer fails here: pick another case"
    assert _reader_events(x) == []
    assert _events(x, **N) == []


@pytest.mark.xfail(strict=True, reason="8-talker babble whose talkers are all silent in the stream's first "
                   "0.1 s: the level reader's first floor is that dip, and the babble after it lies 10 dB over "
                   "it (real_voices.md, Session 28: L); the shipped config's floor_dip_s is 0 (N4 opt-in: "
                   "test_events_young_floor.py, Session 31: L)")
def test_babble_silent_at_the_streams_start_starts_no_event() -> None:
    """The reader with the shipped ``[detect] floor_dip_s`` (a young floor that a dip shorter than it
    cannot set: N4, test_events_young_floor.py) starts no event on it."""
    from nsa.live.config import LiveConfig

    x = _noise("babble8", 10.0, -30.0, np.random.default_rng([101, 30]))
    cfg = features_config()
    level = band_level(x, SR, FPS, len(mfcc(x, SR, FPS, config=cfg, raw=True)), cfg)
    assert detect_events(level, _reader(floor_dip_s=LiveConfig.load().detect.get("floor_dip_s", 0.0))) == []


@settings(derandomize=True, max_examples=25, deadline=None)
@given(kind=st.sampled_from(["white", "brown", "babble12", "hum50", "hum60"]),
       dbfs=st.integers(-70, -30), seed=st.integers(0, 2 ** 16), block=st.sampled_from([160, 256, 1000]))
def test_a_room_background_starts_no_event_batch_or_streaming(kind: str, dbfs: int, seed: int, block: int) -> None:
    """A room's stationary background or 12-talker babble at any level: no event on the level,
    batch or streamed, so none confirmed; the streamed level is the batch one. (8-talker babble:
    the xfail above.)"""
    print(f"seed {seed}")
    x = _noise(kind, 6.0, float(dbfs), np.random.default_rng(seed))
    cfg = features_config()
    A = mfcc(x, SR, FPS, config=cfg, raw=True)
    e = band_level(x, SR, FPS, len(A), cfg)
    m = StreamingLevel(SR, FPS, cfg)
    es = np.concatenate([m.push(x[i:i + block]) for i in range(0, len(x), block)] + [m.flush()])
    np.testing.assert_allclose(es, e, rtol=0, atol=1e-9)
    assert detect_events(e, _reader()) == []
    assert detect_events(A[:, 0], EventDetector(fps=FPS, **N), level=e) == []
    det = EventDetector(fps=FPS, **N)
    assert [det.push(a, False, v) for a, v in zip(A[:, 0], es)].count("onset") == 0


def test_the_level_is_the_column_where_the_floor_is_at_its_pin(rng) -> None:
    """Below the front end's -70 dBFS pin the column reads the level over the pin: the level
    reader sees the same rises there (a clean take's voice is read as before)."""
    cfg = features_config()
    x = _noise("white", 2.0, -85.0, rng)
    x[SR // 2:SR] += 0.05 * np.sin(2 * np.pi * 440 * np.arange(SR // 2) / SR)
    A = mfcc(x, SR, FPS, config=cfg, raw=True)
    level = band_level(x, SR, FPS, len(A), cfg)
    np.testing.assert_allclose(level - cfg.min_floor_dbfs / _DB, A[:, 0], atol=1e-9)


def test_a_voice_in_hum_and_babble_is_found_on_time(rng, make_bursts) -> None:
    """Laugh-like bursts 15 dB over 50 Hz hum and over 12-talker babble: the level reader alone
    finds one event, onset within 0.1 s of the voice's start. Confirmed, the plain detector's event
    is kept whole: one event holding the voice, from the plain detector's onset (in this babble
    that onset is a floor drop 1.85 s before the voice: the early start the plain detector has,
    which confirming keeps; real_voices.md "Session 29: L")."""
    laugh = make_bursts(rng, n_bursts=6, on_s=0.12, off_s=0.15, level=0.05)
    for kind in ("hum50", "babble12"):
        x = _noise(kind, 2.0 + len(laugh) / SR + 2.0, -20.0 - 15.0, rng)
        x[2 * SR:2 * SR + len(laugh)] += laugh * (10 ** (-20 / 20) / np.sqrt(np.mean(laugh ** 2)))
        events = _reader_events(x)
        assert len(events) == 1, (kind, events)
        assert abs(events[0].onset / FPS - 2.0) < 0.1, (kind, events[0])
        confirmed, plain = _events(x, **N), _events(x, **P)
        assert len(confirmed) == 1, (kind, confirmed)
        assert confirmed[0].onset / FPS < 2.0 + 0.1 and confirmed[0].offset / FPS > 2.0 + len(laugh) / SR
        assert confirmed[0].onset == next(ev.onset for ev in plain if ev.offset / FPS > 2.0)


def test_the_live_pipeline_feeds_the_level_as_replay_does(tiny_bank, tiny_retarget, rig, rng, make_bursts) -> None:
    """With level_s the live pipeline's detector is fed StreamingLevel: on 12-talker babble whose dip
    steps the column up, live and replay find the same events: none confirmed, where the plain
    detector alone finds one. With a laugh in it, the plain detector's event holds the laugh and is
    confirmed (the same in both). (Until session 29 this was 8-talker babble seed 101 with a laugh at
    5 s: that clip is the level reader's known miss, babble silent at the stream's start, where the
    level confirms the plain detector's babble event, so it has no babble-only event to remove.)"""
    from nsa.cli import build_gate
    from nsa.live.config import LiveConfig
    from nsa.live.pipeline import LivePipeline
    from nsa.live.replay import synthesize_clip
    from nsa.live.sources import ArraySource

    babble_only = _noise("babble12", 6.0, -30.0, np.random.default_rng([100, 30]))
    with_laugh = babble_only.copy()
    laugh = make_bursts(rng, n_bursts=5, on_s=0.12, off_s=0.15, level=0.3)
    with_laugh[int(3.5 * SR):int(3.5 * SR) + len(laugh)] += laugh
    spans = {}
    for clip, x in (("babble", babble_only), ("laugh", with_laugh)):
        for name, extra in (("N", N), ("P", P)):
            detect = {**LiveConfig.load().detect, **extra}
            gate, clock = build_gate("mock", rig)
            pipe = LivePipeline(tiny_bank, tiny_retarget, gate, config=LiveConfig.load(detect=detect), frame_clock=clock)
            assert (pipe.level is not None) == (name == "N")
            res = pipe.run(ArraySource(x.astype(np.float32), SR))
            _, info = synthesize_clip(tiny_bank, x.astype(np.float32), detect=detect)
            live = [round(e["start_s"], 3) for e in res.events]   # (a live event open at the end has no end)
            offline = [(round(e["start_s"], 3), round(e["end_s"], 3)) for e in info["events"]]
            assert live == [a for a, _ in offline], (clip, name, live, offline)
            spans[clip, name] = offline
    assert spans["babble", "N"] == [] and len(spans["babble", "P"]) == 1, spans
    assert spans["laugh", "N"] == spans["laugh", "P"] and len(spans["laugh", "N"]) == 1, spans
    start, end = spans["laugh", "N"][0]
    assert start < 3.5 and end > 3.5 + len(laugh) / SR


def test_level_s_is_checked_and_read_from_live_toml(tmp_path) -> None:
    from nsa.live.config import LIVE_CONFIG, LiveConfig

    with pytest.raises(InputError, match="level_s"):
        EventDetector(level_s=-0.1)
    with pytest.raises(InputError, match="level_s"):
        EventDetector(level_s=float("nan"))
    # (the shipped file's own level_s line, if it has one, taken out first: a key twice is a TOML error)
    text = re.sub(r"(?m)^level_s = .*\n", "", LIVE_CONFIG.read_text())
    p = tmp_path / "live.toml"
    p.write_text(text.replace("[detect]\n", "[detect]\nlevel_s = 0.2\n", 1))
    assert LiveConfig.load(p).detect["level_s"] == 0.2
    p.write_text(text.replace("[detect]\n", "[detect]\nlevel_s = 3.0\n", 1))
    with pytest.raises(InputError, match="level_s"):
        LiveConfig.load(p)
