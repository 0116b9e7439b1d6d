"""``floors = "relative-gated"`` (V4, issue 9 item 1): ``"relative"``'s gain-free front end, except
that for ``floor_window_s`` after a frame of digital silence the energy column is front end 2's (read
against its -70 dBFS pin), so a noise-gated voice keeps its event (``"relative"`` loses it:
docs/results/real_voices.md "Session 26: L"). A gain moves no feature of a recording with no digital
silence, and with digital silence only the energy column inside that span; streaming equals batch;
the option is recorded, so old files read their own front end."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.features import MfccConfig, StreamingMfcc, check_front_end, front_end_record, mfcc
from nsa.live.events import EventDetector
from tests.nsa.test_features_relative import assert_streaming_equals_batch

SR = 48000
HOP = 800  # 48 kHz / 60 fps; the default window is one hop, no padding
_DB = 10 / np.log(10)
GATED = dict(floors="relative-gated")
WINDOW = 240  # floor_window_s 4 s at 60 fps


def _voice(seconds: float, floor_dbfs: float, rng: np.random.Generator) -> np.ndarray:
    """Harmonic bursts at about -13 dBFS peak, twice a second, over white noise at ``floor_dbfs``."""
    t = np.arange(int(seconds * SR)) / SR
    tone = sum(np.sin(2 * np.pi * f * t) / k for k, f in enumerate((180, 360, 540, 1080, 2160), 1))
    gate = np.clip(np.sin(2 * np.pi * 2 * t) * 4, 0, 1)
    return 0.1 * tone * gate + rng.normal(0, 10 ** (floor_dbfs / 20), t.size)


def _after_silence(x: np.ndarray) -> np.ndarray:
    """Per frame, computed here from the samples: does this frame or one of the 239 before it hold
    48 (1 ms) exact zeros in a row of the pre-emphasised signal (zero where a sample and the one
    before it are)?"""
    z = x == 0
    z[1:] &= z[:-1]
    n = len(x) // HOP
    silent = np.zeros(n, bool)
    for t in range(n):
        run = 0
        for v in z[t * HOP:(t + 1) * HOP]:
            run = run + 1 if v else 0
            if run >= 48:
                silent[t] = True
                break
    return np.array([silent[max(0, t - WINDOW + 1): t + 1].any() for t in range(n)])


@settings(derandomize=True, max_examples=30, deadline=None)
@given(gain_db=st.floats(-40, 30), floor_dbfs=st.floats(-110, -40), cmvn=st.sampled_from(["none", "event"]))
def test_with_no_digital_silence_a_gain_moves_no_feature(gain_db: float, floor_dbfs: float, cmvn: str) -> None:
    """Rule (a)'s first half: every column of every frame equal to 1e-9 (float64 rounding is ~1e-13)."""
    rng = np.random.default_rng(int(-floor_dbfs * 1000))
    x = _voice(2.0, floor_dbfs, rng)
    assert not (x == 0).any()
    a, b = mfcc(x, SR, cmvn=cmvn, **GATED), mfcc(10 ** (gain_db / 20) * x, SR, cmvn=cmvn, **GATED)
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)


@settings(derandomize=True, max_examples=30, deadline=None)
@given(gain_db=st.floats(-40, 30), floor_dbfs=st.floats(-110, -40),
       spans=st.lists(st.tuples(st.sampled_from([0.0, 1.0]) | st.floats(0, 1), st.integers(1, 40000)),
                      min_size=1, max_size=3))
def test_with_digital_silence_a_gain_moves_only_the_energy_column_after_it(
        gain_db: float, floor_dbfs: float, spans: list[tuple[float, int]]) -> None:
    """Rule (a)'s second half: the cepstra equal to 1e-9 everywhere, the energy column to 1e-9 on
    every frame outside the span after digital silence (found here from the samples); inside it the
    column may move (front end 2's pin), by at most the gain (printed)."""
    rng = np.random.default_rng(int(-floor_dbfs * 1000) + len(spans))
    x = _voice(6.0, floor_dbfs, rng)
    for where, n in spans:
        a0 = int(where * (len(x) - 1))
        x[a0:a0 + n] = 0.0
    g = 10 ** (gain_db / 20)
    a, b = mfcc(x, SR, raw=True, **GATED), mfcc(g * x, SR, raw=True, **GATED)
    span = _after_silence(x)
    np.testing.assert_allclose(b[:, 1:], a[:, 1:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(b[~span, 0], a[~span, 0], rtol=0, atol=1e-9)
    moved = np.abs(b[:, 0] - a[:, 0])
    print(f"gain {gain_db:.1f} dB: {span.sum()} of {len(span)} frames after silence, max |diff| "
          f"{moved.max() * _DB:.2f} dB (outside {moved[~span].max(initial=0) * _DB:.1e})")
    assert moved.max() <= abs(2 * np.log(g)) + 1e-9


def test_the_column_is_front_end_2s_after_silence_and_relatives_elsewhere(rng: np.random.Generator) -> None:
    """The definition, frame for frame: 1 s of a voice over a -90 dBFS floor (under front end 2's
    -70 dBFS pin), 0.5 s of digital zeros (frames 60-89), then 6 s of it again: the span runs from
    the first silent frame to 239 frames after the last."""
    v = _voice(7.0, -90.0, rng)
    x = np.concatenate([v[:SR], np.zeros(SR // 2), v[SR:]])
    gated, v2, v3 = (mfcc(x, SR, raw=True, floors=f) for f in ("relative-gated", "absolute", "relative"))
    span = _after_silence(x)
    assert not span[:60].any() and span[60:89 + WINDOW].all() and not span[89 + WINDOW:].any()
    np.testing.assert_array_equal(gated[span, 0], v2[span, 0])
    np.testing.assert_array_equal(gated[~span, 0], v3[~span, 0])
    np.testing.assert_array_equal(gated[:, 1:], v3[:, 1:])
    # neither alone: in the span V3 reads the -90 dBFS floor, outside it V2 reads its pin
    assert np.abs(gated[span, 0] - v3[span, 0]).max() * _DB > 10
    assert np.abs(gated[~span, 0] - v2[~span, 0]).max() * _DB > 10


def test_a_noise_gated_voice_keeps_its_event() -> None:
    """A noise-gated corpus take (86 % digital zeros: a gate 9.7 dB over an 8.9 dB-SNR noise passes
    only the voice): ``"relative"`` reads its column against the voice's own quietest passed frame
    (peak 2.7 dB, no event); ``"relative-gated"`` against front end 2's pin, as front end 2 does."""
    from nsa.corpus.make import TakeSpec, generate_take

    x = generate_take(TakeSpec(2, "laugh", 9, 0, 60, SR, 0.3, 1.5, "world"))[0].astype(np.float64)
    assert (x == 0).mean() > 0.8

    def onsets(floors: str) -> int:
        det = EventDetector()
        return sum(det.push(e) == "onset" for e in mfcc(x, SR, raw=True, floors=floors)[:, 0])

    assert onsets("relative") == 0
    assert onsets("relative-gated") == onsets("absolute") > 0
    np.testing.assert_array_equal(mfcc(x, SR, raw=True, **GATED)[:, 0], mfcc(x, SR, raw=True)[:, 0])


@settings(derandomize=True, max_examples=25, deadline=None)
@given(blocks=st.lists(st.integers(1, 4000), min_size=1, max_size=25), sr=st.sampled_from([48000, 16000, 44100]),
       win_s=st.sampled_from([None, 0.04]), spans=st.lists(st.tuples(st.floats(0, 1), st.integers(1, 20000)), max_size=3),
       denoise=st.sampled_from([0.0, 2.0]))
def test_streaming_equals_batch(blocks: list[int], sr: int, win_s: float | None, spans: list[tuple[float, int]],
                                denoise: float) -> None:
    rng = np.random.default_rng(sum(blocks) + sr)
    x = rng.normal(0, 0.1, sum(blocks))
    x[: len(x) // 3] *= 1e-4  # a quiet start then louder: the floor and level trackers have work to do
    for where, n in spans:
        a0 = int(where * (len(x) - 1))
        x[a0:a0 + n] = 0.0
    assert_streaming_equals_batch(x, sr, blocks, win_s=win_s, floor_window_s=0.2, level_window_s=0.2,
                                  denoise=denoise, **GATED)


def test_the_option_is_recorded_and_read_back() -> None:
    """A file made with it records it (so every cache keyed by the record gets its own key), reads it
    back, and differs from front end 2's and ``"relative"``'s records; an old file reads front end 2."""
    recs = {f: front_end_record(MfccConfig(floors=f)) for f in ("absolute", "relative", "relative-gated")}
    assert recs["relative-gated"]["floors"] == "relative-gated"
    assert check_front_end(recs["relative-gated"]).floors == "relative-gated"
    assert len({repr(sorted(r.items())) for r in recs.values()}) == 3
    assert check_front_end(recs["absolute"]).floors == "absolute"
    with pytest.raises(Exception, match="floors"):
        MfccConfig.from_mapping({"floors": "gated"})
