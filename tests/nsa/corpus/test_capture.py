"""A phone's capture processing (nsa.corpus.capture). Automatic gain control: the compression curve
is WebRTC AGC1's shape (at most the compression gain, 0 dB at the target, ratio 3, the limiter
above), a quiet part is lifted towards a loud one by up to the compression gain, the result does
not depend on the input's level (the adaptive stage), silence stays silent. Noise suppression:
steady noise is attenuated by up to its level's floor and no further, a voice over it kept, the
STFT reconstructs exactly at unit gain, a long steady breath is learnt as noise. The voice-note
codec (Opus) keeps a take's length, timing and a voiced sound's level. The draws stay in
their documented ranges, and a world take without them is byte-identical to the shipped one."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.corpus.capture import (AGC_RANGES, AGC_RATIO, NO_CAPTURE, NS_LEVELS, OPUS_RANGES, Capture, agc, agc_gain_db,
                                draw_agc, draw_ns, draw_opus, noise_suppress, opus_roundtrip)
from nsa.corpus.channel import Channel, apply_channel

SR = 16000


def _db(x: np.ndarray) -> float:
    return float(20 * np.log10(np.sqrt(np.mean(np.asarray(x, dtype=float) ** 2))))


def _quiet_then_loud(contrast_db: float, seconds: float = 3.0) -> np.ndarray:
    t = np.arange(int(seconds * SR)) / SR
    amp = np.where(t < seconds / 2, 0.3 * 10 ** (-contrast_db / 20), 0.3)
    return amp * np.sin(2 * np.pi * 210 * t)


@settings(derandomize=True, max_examples=80, deadline=None)
@given(target=st.floats(-31.0, 0.0), gain=st.floats(0.0, 30.0),
       levels=st.lists(st.floats(-120.0, 10.0), min_size=2, max_size=20))
def test_the_curve_is_a_compressor_with_a_limiter(target: float, gain: float, levels: list[float]) -> None:
    lv = np.sort(np.array(levels))
    g = agc_gain_db(lv, target, gain)
    assert np.all(g <= gain + 1e-9)                  # never more than the compression gain
    assert np.all(np.diff(g) <= 1e-9)                # louder in, less gain
    out = lv + g
    assert np.all(np.diff(out) >= -1e-9)             # but never a quieter output (no inversion)
    assert np.all(out <= target + 1e-9)              # the limiter: nothing above the target
    below = (lv <= target) & ((target - lv) * (1 - 1 / AGC_RATIO) <= gain)
    np.testing.assert_allclose(g[below], (target - lv[below]) * (1 - 1 / AGC_RATIO), atol=1e-9)
    assert float(agc_gain_db(np.array([target]), target, gain)[0]) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("gain", [6.0, 9.0, 12.0])
def test_a_quiet_part_is_lifted_towards_a_loud_one_by_the_compression_gain(gain: float) -> None:
    """30 dB between a quiet and a loud half (a breath before a voiced exhale): with a fast
    release the contrast shrinks by the full compression gain, the loud half's peak at the target."""
    x = _quiet_then_loud(30.0)
    y = agc(x, SR, -3.0, gain, 0.065)
    half = len(x) // 2
    before = _db(x[half + SR // 2:]) - _db(x[: half - SR // 4])
    after = _db(y[half + SR // 2:]) - _db(y[: half - SR // 4])
    assert before == pytest.approx(30.0, abs=0.05)
    assert after == pytest.approx(30.0 - gain, abs=0.3)
    assert 20 * np.log10(np.abs(y).max()) == pytest.approx(-3.0, abs=0.2)


def test_a_slow_release_holds_the_gain_down_after_a_loud_sound() -> None:
    """1 s loud then 3 s 30 dB quieter: with a 1 s release the quiet part's first 300 ms get much
    less gain than with 65 ms (the envelope still remembers the loud part); 2.5 s on, both have
    forgotten it."""
    t = np.arange(4 * SR) / SR
    x = np.where(t < 1.0, 0.3, 0.3 * 10 ** (-30 / 20)) * np.sin(2 * np.pi * 210 * t)
    fast, slow = (agc(x, SR, -3.0, 9.0, r) for r in (0.065, 1.0))
    start = slice(SR + SR // 100, SR + 3 * SR // 10)
    assert _db(fast[start]) - _db(slow[start]) > 4.0
    assert _db(fast[-SR // 2:]) == pytest.approx(_db(slow[-SR // 2:]), abs=0.3)


@settings(derandomize=True, max_examples=30, deadline=None)
@given(scale_db=st.floats(-40.0, 0.0), target=st.floats(-9.0, -3.0), gain=st.floats(6.0, 12.0),
       release=st.floats(0.065, 1.0))
def test_the_output_does_not_depend_on_the_input_level(scale_db: float, target: float, gain: float,
                                                       release: float) -> None:
    """The adaptive stage brings the take's peak to the target, so a static gain before the AGC
    (the channel's peak level) changes nothing after it."""
    x = _quiet_then_loud(25.0, 1.0)
    y0 = agc(x, SR, target, gain, release)
    y1 = agc(x * 10 ** (scale_db / 20), SR, target, gain, release)
    np.testing.assert_allclose(y1, y0, atol=1e-9)


def test_silence_stays_silent_and_lengths_are_kept() -> None:
    x = np.r_[np.zeros(SR // 2), _quiet_then_loud(20.0, 1.0), np.zeros(SR // 3 + 7)]
    y = agc(x, SR, -6.0, 9.0, 0.3)
    assert len(y) == len(x) and np.all(y[: SR // 2] == 0.0) and np.all(y[-(SR // 3):] == 0.0)
    assert np.array_equal(agc(np.zeros(1000), SR, -3.0, 9.0, 0.1), np.zeros(1000))
    assert agc(np.zeros(0), SR, -3.0, 9.0, 0.1).size == 0


@settings(derandomize=True, max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_draws_stay_inside_the_documented_ranges_whatever_the_odds(seed: int) -> None:
    got = draw_agc(np.random.default_rng(seed), {**AGC_RANGES, "p_agc": 1.0})
    assert set(got) == {"agc_target_dbfs", "agc_gain_db", "agc_release_s"}
    for key, value in got.items():
        lo, hi = AGC_RANGES[key]
        assert lo <= value <= hi, (key, value)
    half = draw_agc(np.random.default_rng(seed))  # p_agc 0.5: the same take gets the same AGC or none
    assert half in ({}, got)
    assert draw_agc(np.random.default_rng(seed), {**AGC_RANGES, "p_agc": 0.0}) == {}


def test_about_half_the_takes_get_it_at_the_documented_odds() -> None:
    rng = np.random.default_rng(0)
    share = np.mean([bool(draw_agc(rng)) for _ in range(2000)])
    assert 0.45 < share < 0.55


def test_the_channel_runs_it_after_the_gate_and_only_when_drawn() -> None:
    x = _quiet_then_loud(30.0, 2.0)
    base = Channel(snr_db=40.0, noise="stationary", peak_dbfs=-12.0)
    with_agc = Channel(snr_db=40.0, noise="stationary", peak_dbfs=-12.0, agc_target_dbfs=-3.0, agc_gain_db=9.0,
                       agc_release_s=0.065)
    y0 = apply_channel(x, SR, base, np.random.default_rng(3))
    y1 = apply_channel(x, SR, with_agc, np.random.default_rng(3))
    np.testing.assert_allclose(y1, agc(y0.astype(np.float64), SR, -3.0, 9.0, 0.065), atol=1e-6)
    assert "agc_gain_db" not in base.to_dict() and with_agc.to_dict()["agc_gain_db"] == 9.0


def test_a_world_take_without_capture_is_the_shipped_one_and_with_it_the_same_take_processed() -> None:
    from nsa.corpus.voice_world import world_take

    a0, i0 = world_take(201, "yawn", 1, 0)
    a_off, i_off = world_take(201, "yawn", 1, 0, capture=Capture(p_agc=0.0, p_ns=0.0))
    assert np.array_equal(a0, a_off) and i0["channel"] == i_off["channel"]
    for cap, keys in ((Capture(p_agc=1.0), {"agc_target_dbfs", "agc_gain_db", "agc_release_s"}),
                      (Capture(p_ns=1.0), {"ns_over_subtraction", "ns_min_gain"}),
                      (Capture(p_opus=1.0), {"opus_kbps"})):
        a1, i1 = world_take(201, "yawn", 1, 0, capture=cap)
        assert set(i1["channel"]) - set(i0["channel"]) == keys
        assert {k: v for k, v in i1["channel"].items() if k not in keys} == i0["channel"]
        assert len(a1) == len(a0) and not np.allclose(a1, a0)


def test_a_studio_take_gets_no_capture_processing() -> None:
    from nsa.corpus.channel import draw_channel
    from nsa.corpus.voice_world import WORLD_CHANNEL_RANGES, world_take
    from nsa.markers import ACTIONS

    key = ACTIONS.index("sneeze")  # the take's channel stream, as voice_world seeds it
    studio = next(i for i in range(300)
                  if draw_channel(np.random.default_rng([0, i, key, 1, 0xC4A]), WORLD_CHANNEL_RANGES) == Channel())
    a0, i0 = world_take(studio, "sneeze", 1, 0)
    a1, i1 = world_take(studio, "sneeze", 1, 0, capture=Capture(p_agc=1.0, p_ns=1.0))
    assert i1["channel"] == i0["channel"] == Channel().to_dict() and np.array_equal(a0, a1)


def test_the_cache_tag_names_only_what_is_drawn() -> None:
    assert NO_CAPTURE.tag() == "" and Capture(p_agc=0.0, p_ns=0.0) == NO_CAPTURE
    tags = [c.tag() for c in (Capture(p_agc=0.5), Capture(p_agc=1.0), Capture(p_ns=1.0), Capture(p_opus=1.0),
                              Capture(p_agc=1.0, p_ns=1.0))]
    assert len(set(tags)) == len(tags), tags  # every pair apart (a chained != compared neighbours only)
    assert "agc" in Capture(p_agc=0.5).tag() and "ns" in Capture(p_ns=0.5).tag()


def _steady_noise(seconds: float, seed: int = 0, level: float = 0.01) -> np.ndarray:
    return level * np.random.default_rng(seed).standard_normal(int(seconds * SR))


def test_unit_gain_reconstructs_the_input_exactly() -> None:
    x = _steady_noise(1.37) + _quiet_then_loud(10.0, 1.37)
    np.testing.assert_allclose(noise_suppress(x, SR, 1.0, 1.0), x, atol=1e-12)
    assert noise_suppress(np.zeros(0), SR, 1.0, 0.25).size == 0
    assert np.array_equal(noise_suppress(np.zeros(999), SR, 1.0, 0.25), np.zeros(999))


@pytest.mark.parametrize("over, floor", NS_LEVELS)
def test_steady_noise_falls_by_at_most_the_levels_floor_and_a_voice_over_it_is_kept(over: float,
                                                                                  floor: float) -> None:
    t = np.arange(3 * SR) / SR
    tone = np.where((t > 1.0) & (t < 2.0), 0.3, 0.0) * np.sin(2 * np.pi * 220 * t)
    x = _steady_noise(3.0) + tone
    y = noise_suppress(x, SR, over, floor)
    drop = _db(x[-SR // 2:]) - _db(y[-SR // 2:])
    assert 3.0 < drop <= -20 * np.log10(floor) + 0.5, drop   # suppressed, never below the floor
    voice = slice(int(1.1 * SR), int(1.9 * SR))
    assert abs(_db(y[voice]) - _db(x[voice])) < 0.5           # 30 dB above the noise: kept


def test_a_long_steady_breath_is_learnt_as_noise() -> None:
    """0.5 s of room noise, then 3 s of a breath 20 dB above it: the 2 s quantile learns the
    breath, so its last second is attenuated far more than its first (what a phone's suppressor
    does to a yawn's inspiration; ~1 and ~7 dB at the 18 dB level)."""
    room = _steady_noise(3.5, 1, 0.001)
    breath = np.r_[np.zeros(SR // 2), _steady_noise(3.0, 2, 0.01)]
    x = room + breath
    y = noise_suppress(x, SR, 1.0, 0.125)
    first, last = slice(SR // 2 + SR // 10, SR + SR // 2), slice(int(2.5 * SR), int(3.5 * SR))
    lost_first = _db(x[first]) - _db(y[first])
    lost_last = _db(x[last]) - _db(y[last])
    assert lost_first < 3.0 and lost_last > 5.0 and lost_last > lost_first + 4.0, (lost_first, lost_last)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_noise_suppression_draws_are_documented_levels(seed: int) -> None:
    got = draw_ns(np.random.default_rng(seed), {"p_ns": 1.0})
    assert (got["ns_over_subtraction"], got["ns_min_gain"]) in NS_LEVELS
    assert draw_ns(np.random.default_rng(seed)) in ({}, got)
    assert draw_ns(np.random.default_rng(seed), {"p_ns": 0.0}) == {}


def test_the_voice_note_codec_keeps_length_timing_and_a_voiced_level() -> None:
    t = np.arange(2 * SR) / SR
    x = np.where(t > 0.5, 0.3, 0.0) * np.sin(2 * np.pi * 300 * t)
    for kbps in OPUS_RANGES["opus_kbps"]:
        y = opus_roundtrip(x, SR, kbps)
        assert len(y) == len(x)
        seg = slice(SR, SR + SR // 4)
        lag = int(np.argmax(np.correlate(y[seg], x[seg], "full"))) - (SR // 4 - 1)
        assert abs(lag) <= 2, lag                                    # the decoder's pre-skip applied
        assert abs(_db(y[SR:]) - _db(x[SR:])) < 1.0                  # a vowel-like tone survives
        assert np.abs(y[: int(0.4 * SR)]).max() < 1e-3               # and silence stays quiet
    assert opus_roundtrip(np.zeros(0), SR, 16.0).size == 0


@settings(derandomize=True, max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_codec_draws_stay_inside_the_documented_range(seed: int) -> None:
    got = draw_opus(np.random.default_rng(seed), {**OPUS_RANGES, "p_opus": 1.0})
    lo, hi = OPUS_RANGES["opus_kbps"]
    assert lo <= got["opus_kbps"] <= hi
    assert draw_opus(np.random.default_rng(seed)) in ({}, got)
    assert draw_opus(np.random.default_rng(seed), {**OPUS_RANGES, "p_opus": 0.0}) == {}
