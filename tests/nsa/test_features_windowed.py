"""The batch front end computes a clip's frames a window at a time (``nsa.features.WINDOW_FRAMES``):
its memory is bounded by the window, not the clip (one call over a 207 s clip held 0.6 GB of
frames and spectra), and every value is bit for bit the one-call value, whatever the clip's
length, rate, front-end options and digital silence."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.errors import InputError
from nsa.features import (WINDOW_FRAMES, ZERO_RUN_S, MfccConfig, _energy_column, _holds_digital_silence, _Kernel,
                          _noise_floor, _preemphasis, _raw, digital_silence, frame_count, frame_start, mfcc)

# What the options change inside the window loop's state: the floors, the running level, the
# enhancer's recursions, a window longer than the hop (frames overlap across windows).
OPTIONS = [{}, {"floors": "relative"}, {"floors": "relative-gated"}, {"denoise": 0.8},
           {"dereverb_rt60": 0.5, "denoise": 0.3}, {"level_floor_db": 40.0}, {"win_s": 0.025},
           {"energy": "absolute"}]


def _one_call(x: np.ndarray, sr: int, fps: float, n_frames: int | None, cfg: MfccConfig) -> np.ndarray:
    """The reference: every frame of the clip in one kernel call (the front end before windows)."""
    x = np.asarray(x, dtype=np.float64)
    k = _Kernel(sr, fps, cfg)
    n = frame_count(x.size, sr, fps) if n_frames is None else n_frames
    starts = frame_start(np.arange(n), sr, fps)
    y = np.zeros(max(int(starts[-1]) + k.win if n else 0, k.pad + x.size))
    y[k.pad: k.pad + x.size] = _preemphasis(x, cfg.preemph, 0.0)
    log_e, feat, silent = k(y[starts[:, None] + np.arange(k.win)[None, :]], k.state())
    feat[:, 0] = _energy_column(log_e, silent, _noise_floor(fps, cfg), cfg)
    return feat


def _clip(seed: int, n: int, sr: int) -> np.ndarray:
    """Noise at a level that wanders over 60 dB, with runs of exact zeros (digital silence), float32."""
    rng = np.random.default_rng(seed)
    seg = sr // 4  # a new level every 0.25 s
    levels = 10.0 ** rng.uniform(-3.5, -0.5, size=n // seg + 1)
    x = rng.normal(size=n) * np.repeat(levels, seg)[:n]
    for _ in range(rng.integers(0, 4)):
        a = int(rng.integers(0, max(1, n)))
        x[a:a + int(rng.integers(0, sr // 2))] = 0.0
    return x.astype(np.float32)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), seconds=st.floats(0.0, 9.0), sr=st.sampled_from([48000, 16000, 44100, 8000]),
       fps=st.sampled_from([60.0, 50.0, 59.94]), opt=st.sampled_from(OPTIONS), window=st.sampled_from([64, 128, 192]),
       extra=st.integers(0, 70))
def test_windows_give_the_one_call_values_bit_for_bit(seed, seconds, sr, fps, opt, window, extra) -> None:
    print(f"seed {seed}")
    x = _clip(seed, int(seconds * sr), sr)
    cfg = MfccConfig.resolve(None, **opt)
    n = frame_count(x.size, sr, fps) + extra  # frames past the end: computed on zero padding
    np.testing.assert_array_equal(_raw(x, sr, fps, n, cfg, window=window), _one_call(x, sr, fps, n, cfg))
    np.testing.assert_array_equal(_raw(x, sr, fps, None, cfg, window=window), _one_call(x, sr, fps, None, cfg))


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), seconds=st.floats(0.0, 40.0), sr=st.sampled_from([48000, 16000]))
def test_the_digital_silence_marks_are_the_one_call_marks(seed, seconds, sr) -> None:
    """Up to 40 s: past WINDOW_FRAMES (17 s at 60 fps), the window digital_silence uses."""
    print(f"seed {seed}")
    x = _clip(seed, int(seconds * sr), sr)
    cfg = MfccConfig.resolve(None, win_s=0.03)
    k = _Kernel(sr, 60.0, cfg)
    n = frame_count(x.size, sr, 60.0)
    starts = frame_start(np.arange(n), sr, 60.0)
    y = np.zeros(max(int(starts[-1]) + k.win if n else 0, k.pad + x.size))
    y[k.pad: k.pad + x.size] = _preemphasis(np.asarray(x, dtype=np.float64), cfg.preemph, 0.0)
    expected = _holds_digital_silence(y[starts[:, None] + np.arange(k.win)[None, :]], int(round(ZERO_RUN_S * sr)))
    np.testing.assert_array_equal(digital_silence(x, sr, 60.0, config=cfg), expected.reshape(n))


def test_the_shipped_window_on_a_clip_of_several_windows() -> None:
    print("seed 11")
    x = _clip(11, 45 * 16000, 16000)
    cfg = MfccConfig.resolve(None)
    assert frame_count(x.size, 16000, 60.0) > 2 * WINDOW_FRAMES
    np.testing.assert_array_equal(mfcc(x, 16000, 60.0, config=cfg, raw=True), _one_call(x, 16000, 60.0, None, cfg))


def test_a_longer_clip_needs_no_more_memory() -> None:
    """20 s and 60 s of 48 kHz audio: one call held 60 and 180 MB of frames and spectra; windows
    hold the same few tens of MB for both (the features themselves are 6 kB a second)."""
    rng = np.random.default_rng(3)
    print("seed 3")
    peaks = []
    for seconds in (20, 60):
        x = (0.1 * rng.normal(size=seconds * 48000)).astype(np.float32)
        tracemalloc.start()
        try:
            A = mfcc(x, 48000, 60)
            peaks.append(tracemalloc.get_traced_memory()[1])
        finally:
            tracemalloc.stop()
        assert A.shape == (seconds * 60, 13)
    assert peaks[1] < peaks[0] + 4e6, f"peak {peaks[0] / 1e6:.0f} MB for 20 s, {peaks[1] / 1e6:.0f} MB for 60 s"


def test_a_window_that_would_regroup_the_rows_is_refused() -> None:
    with pytest.raises(InputError, match="multiple of 64"):
        _raw(np.zeros(48000), 48000, 60, None, MfccConfig.resolve(None), window=777)
