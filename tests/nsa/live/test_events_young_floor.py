"""The level reader's young floor (``[detect] floor_dip_s``, N4; real_voices.md "Session 31: L").

The reader's floor is the 20th percentile of its quiet frames over the last 2 s. A full window needs
0.4 s of them at or under the floor; in the stream's first frames (or after a restart) it holds only a
few, so a dip of 8-talker babble 0.05-0.1 s long (every talker quiet at once) became the floor, and the
babble's return read on_db over it: the band level confirmed the plain detector's babble event (N2),
or the reader started its own. With ``floor_dip_s`` the floor has at least that long of the history at
or under it (all of it while it holds less), so a short dip cannot become the floor, and a quieter room
that lasts is still learnt.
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
from nsa.live.events import (FLOOR_DIP_S, LEVEL_S, EventDetector, LevelReader, StreamingLevel, band_level,
                             detect_events)

SR, FPS = 48000, 60
_DB = 10 / np.log(10)
N2 = {"level_s": LEVEL_S, "floor_dip_s": 0.0}
N4 = {"level_s": LEVEL_S, "floor_dip_s": FLOOR_DIP_S}
KINDS = ("white", "pink", "brown", "babble12", "babble8", "hum50", "hum60")   # bench_noise_events' order


def _int16(v: np.ndarray, dbfs: float) -> np.ndarray:
    """``v`` at ``dbfs`` RMS, quantised to int16 as a WAV holds it."""
    v = v / np.sqrt(np.mean(v ** 2)) * 10 ** (dbfs / 20)
    return np.clip(np.round(v * 32767.0), -32768, 32767) / 32767.0


def _seed28() -> np.ndarray:
    """Session 30's fresh noise clip N2 started an event on: 8-talker babble, -30 dBFS, seed 28, made at
    48 kHz (``bench_noise_events.noise_clip('babble8', -30, 28, 48000)``): every talker quiet 0.45 s in."""
    rng = np.random.default_rng([28, 30, KINDS.index("babble8"), SR, 0x5E28])
    return _int16(babble(10 * SR, SR, rng, talkers=8), -30.0)


def _quiet_at_start() -> np.ndarray:
    """test_events_noise's strict xfail: 8-talker babble whose talkers are all quiet 0.1 s in."""
    return _int16(babble(10 * SR, SR, np.random.default_rng([101, 30]), talkers=8), -30.0)


def _inputs(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    cfg = features_config()
    A = mfcc(x, SR, FPS, config=cfg, raw=True)
    return A[:, 0], band_level(x, SR, FPS, len(A), cfg)


def _spans(events: list) -> list[tuple[int, int]]:
    return [(ev.onset, ev.offset) for ev in events]


@pytest.mark.parametrize("clip", [_seed28, _quiet_at_start])
def test_a_dip_of_babble_in_the_streams_first_second_starts_no_event(clip) -> None:
    """Both clips: N2 announces an event to the clip's end (on the second the reader's own event
    too); with the young floor neither the confirmed detector nor the reader alone starts one."""
    column, level = _inputs(clip())
    assert _spans(detect_events(column, EventDetector(fps=FPS, **N2), level=level)) != [], \
        "N2 no longer fails on this clip: pick another"
    assert detect_events(column, EventDetector(fps=FPS, **N4), level=level) == []
    assert detect_events(level, LevelReader(LEVEL_S, fps=FPS, floor_dip_s=FLOOR_DIP_S)) == []


def _dipped(talkers: int, dbfs: float, seed: int, dip_s: float, dip_len_s: float, seconds: float = 4.0) -> np.ndarray:
    """Babble whose talkers all fall quiet for ``dip_len_s`` at ``dip_s`` (the dip the young floor
    must not learn), int16 at ``dbfs``."""
    v = babble(int(seconds * SR), SR, np.random.default_rng(seed), talkers=talkers)
    a, n = int(dip_s * SR), int(dip_len_s * SR)
    v[a:a + n] *= 10 ** (-40 / 20)
    return _int16(v, dbfs)


@settings(derandomize=True, max_examples=30, deadline=None)
@given(talkers=st.sampled_from([8, 12]), dbfs=st.integers(-60, -30), seed=st.integers(0, 2 ** 16),
       dip_s=st.floats(LEVEL_S, 1.8), dip_len_s=st.floats(0.03, 0.1))
def test_babble_with_a_dip_in_its_first_seconds_starts_no_event(talkers: int, dbfs: int, seed: int,
                                                                 dip_s: float, dip_len_s: float) -> None:
    """Any babble, level and seed, every talker quiet for 0.03-0.1 s anywhere in the floor's first
    window after one level window of babble: no event under N4, batch or streamed (the streamed level
    is the batch one). (A stream that starts in the quiet is the xfail below: the babble's start.)"""
    print(f"talkers {talkers} dbfs {dbfs} seed {seed} dip at {dip_s:.3f} s for {dip_len_s:.3f} s")
    x = _dipped(talkers, float(dbfs), seed, dip_s, dip_len_s)
    column, level = _inputs(x)
    assert detect_events(column, EventDetector(fps=FPS, **N4), level=level) == []
    m = StreamingLevel(SR, FPS, features_config())
    streamed = np.concatenate([m.push(x[i:i + 256]) for i in range(0, len(x), 256)] + [m.flush()])
    det = EventDetector(fps=FPS, **N4)
    assert [det.push(c, False, v) for c, v in zip(column, streamed)].count("onset") == 0


@pytest.mark.xfail(strict=True, reason="a stream that starts quiet (every talker silent for its first 0.1 s, "
                   "the level at the -70 dBFS pin) and then babble: the babble's start is a 40 dB rise, an event "
                   "under N2 and N4 alike (found by session 31's (f); real_voices.md, Session 31: L)")
def test_babble_after_a_quiet_start_starts_no_event() -> None:
    column, level = _inputs(_dipped(8, -30.0, 0, 0.0, 0.094))
    assert detect_events(column, EventDetector(fps=FPS, **N4), level=level) == []


@pytest.mark.slow
def test_babble_after_a_quiet_start_animates_nothing_under_the_background_gate() -> None:
    """The xfail's clip above: its event starts (a sound starting is an event), and the shipped default
    animates it; with the background gate (nsa.background_gate, ``[select] background_gate``) the
    event's content is the room's babble: `other`, nothing animated (real_voices.md "Session 32: L")."""
    from nsa.app.synthesize import bank_and_classifier
    from nsa.hmm.bank_classifier import default_background_gate
    from nsa.hmm.train import default_bank
    from nsa.live.config import LiveConfig
    from nsa.live.replay import synthesize_clip

    cfg = LiveConfig.load()
    bank, clf = bank_and_classifier(default_bank(), default="default")
    x = _dipped(8, -30.0, 0, 0.0, 0.094)

    def replayed() -> list[dict]:
        return synthesize_clip(bank, x, clf, cfg.bank_weight, cfg.min_confidence, dict(cfg.detect))[1]["events"]

    before = replayed()
    assert before and any(ev["animated"] for ev in before), "the shipped default no longer animates it"
    clf.with_background_gate(default_background_gate(bank))
    try:
        after = replayed()
    finally:
        clf.with_background_gate(None)  # the cached classifier object is shared by later tests
    assert [(ev["start_s"], ev["end_s"]) for ev in after] == [(ev["start_s"], ev["end_s"]) for ev in before]
    assert all(not ev["animated"] and ev["gated_by"] == "background" for ev in after)


def test_n2_starts_events_on_the_dipped_babble_the_property_test_draws() -> None:
    """The property test above can fail: on the same kind of clip N2 confirms events (0.1 s dips
    0.1-0.2 s in; seeds printed), so it is the young floor that removes them."""
    started = 0
    for seed in range(12):
        x = _dipped(8, -30.0, seed, 0.1 + 0.01 * seed, 0.1)
        column, level = _inputs(x)
        n2 = detect_events(column, EventDetector(fps=FPS, **N2), level=level)
        print(f"seed {seed}: N2 {_spans(n2)}")
        started += bool(n2)
        assert detect_events(column, EventDetector(fps=FPS, **N4), level=level) == []
    assert started >= 3, started


def test_a_voice_right_after_a_dip_starts_its_event(rng, make_bursts) -> None:
    """Babble whose talkers all fall quiet 0.3 s in, a laugh 0.2 s after the dip, 15 dB over the
    babble: N4 has one event holding the laugh, announced on the frame N2 announces it (within
    0.1 s of the laugh's start), from the same onset."""
    laugh = make_bursts(rng, n_bursts=5, on_s=0.12, off_s=0.15, level=0.05)
    for talkers in (8, 12):
        x = _dipped(talkers, -45.0, 5, 0.3, 0.08, seconds=4.0)
        start = int(0.46 * SR)
        x[start:start + len(laugh)] += laugh * (10 ** ((-45 + 15) / 20) / np.sqrt(np.mean(laugh ** 2)))
        column, level = _inputs(x)
        decided = {}
        for name, extra in (("N2", N2), ("N4", N4)):
            det = EventDetector(fps=FPS, **extra)
            decided[name] = [(k, det.onset_frame) for k, (c, v) in enumerate(zip(column, level))
                             if det.push(c, False, v) == "onset"]
        print(talkers, decided)
        assert decided["N4"] and decided["N4"][0] == decided["N2"][0], decided
        k, onset = decided["N4"][0]
        assert k / FPS - 0.46 < 0.1 and onset / FPS < 0.46 + 0.05, decided
        events = detect_events(column, EventDetector(fps=FPS, **N4), level=level)
        assert any(ev.onset / FPS <= 0.46 + 0.05 and ev.offset / FPS >= 0.46 + len(laugh) / SR for ev in events), events


def _reader_floor(levels_db: np.ndarray, dip_s: float) -> list[float]:
    r = LevelReader(LEVEL_S, fps=FPS, floor_dip_s=dip_s)
    out = []
    for v in levels_db / _DB:
        r.push(v)
        out.append(np.nan if r.floor_db is None else r.floor_db)
    return out


def test_a_short_dip_is_no_floor_and_a_lasting_quiet_is() -> None:
    """A room at -40 dB whose level falls 20 dB for 5 frames (0.08 s) 0.2 s in: N2's young floor
    falls towards the dip, N4's stays at the room. A room that falls 6 dB 0.25 s in and stays there
    (less than on_db: no start inside a sound): N4 learns it too, once floor_dip_s of it (read
    through the 0.1 s mean) is in the history, later than N2."""
    lv = np.full(400, -40.0) + np.random.default_rng(3).normal(0, 0.3, 400)
    lv[12:17] = -60.0
    n2, n4 = _reader_floor(lv, 0.0), _reader_floor(lv, FLOOR_DIP_S)
    assert min(n2[17:]) < -43 and min(n4[17:]) > -41, (min(n2[17:]), min(n4[17:]))
    lv[12:17] = lv[20]
    lv[15:] = -46.0
    n2, n4 = _reader_floor(lv, 0.0), _reader_floor(lv, FLOOR_DIP_S)
    learnt2, learnt4 = (next(k for k in range(15, 400) if f[k] < -45.5) for f in (n2, n4))
    dip, smooth = int(round(FLOOR_DIP_S * FPS)), int(round(LEVEL_S * FPS))
    assert learnt2 <= learnt4 <= 15 + smooth + dip, (learnt2, learnt4)
    assert learnt4 > learnt2   # (the young floor follows a lasting fall, later than N2's)


def test_once_the_history_is_long_enough_the_floor_is_n2s() -> None:
    """The young floor only holds while fewer than floor_dip_s / floor_percentile of the history's
    frames are in it: on a steady room (no event, the same history) the floors are N2's bit for bit
    from there on, and higher before it."""
    lv = -45.0 + np.random.default_rng(4).normal(0, 1.0, 600)
    n2, n4 = _reader_floor(lv, 0.0), _reader_floor(lv, FLOOR_DIP_S)
    dip = int(round(FLOOR_DIP_S * FPS))
    full = 5 + int(np.ceil((dip - 1) / 0.2)) + 1    # first whole window at frame 5; (k - 1) * 0.2 >= dip - 1
    np.testing.assert_array_equal(n4[full:], n2[full:])
    assert all(a >= b for a, b in zip(n4[5:full], n2[5:full])) and any(a > b for a, b in zip(n4[5:full], n2[5:full]))


def test_floor_dip_s_is_checked_and_read_from_live_toml(tmp_path) -> None:
    from nsa.live.config import LIVE_CONFIG, LiveConfig

    for bad in (-0.1, float("nan"), 2.5):
        with pytest.raises(InputError, match="floor_dip_s"):
            EventDetector(level_s=LEVEL_S, floor_dip_s=bad)
    text = re.sub(r"(?m)^floor_dip_s = .*\n", "", LIVE_CONFIG.read_text())
    p = tmp_path / "live.toml"
    p.write_text(text.replace("[detect]\n", "[detect]\nfloor_dip_s = 0.3\n", 1))
    assert LiveConfig.load(p).detect["floor_dip_s"] == 0.3
    reader = EventDetector(fps=FPS, **LiveConfig.load(p).detect).reader
    assert reader is not None and reader.dip == 18
    p.write_text(text.replace("[detect]\n", "[detect]\nfloor_dip_s = 3.0\n", 1))
    with pytest.raises(InputError, match="floor_dip_s"):
        LiveConfig.load(p)
