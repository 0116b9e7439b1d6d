"""A long clip at another rate is resampled in pieces (``nsa.io.audio.RESAMPLE_BLOCK``): bit for bit
what one resample_poly call gives, in memory bounded by the piece, not the clip (one call held
the clip in float64 at both rates: 430 MB for ten minutes of 16 kHz audio made 48 kHz)."""

from __future__ import annotations

import tracemalloc
from math import gcd
from pathlib import Path

import numpy as np
import soundfile as sf
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import resample_poly

from nsa.io.audio import load_audio, resample

RATES = [8000, 11025, 16000, 22050, 32000, 44100, 48000, 96000]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), sr_from=st.sampled_from(RATES), sr_to=st.sampled_from([16000, 44100, 48000]),
       n=st.integers(1, 30000), block=st.sampled_from([64, 1000, 4096, 1 << 18]))
def test_pieces_give_the_one_call_samples_bit_for_bit(seed, sr_from, sr_to, n, block) -> None:
    print(f"seed {seed}")
    x = (np.random.default_rng(seed).normal(size=n) * 0.3).astype(np.float32)
    g = gcd(sr_from, sr_to)
    one_call = resample_poly(x.astype(np.float64), sr_to // g, sr_from // g).astype(np.float32)
    got = resample(x, sr_from, sr_to, block=block)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, one_call)


def test_a_long_clip_is_read_in_little_more_than_its_samples(tmp_path: Path) -> None:
    """120 s of 16 kHz audio read at 48 kHz: the traced peak under twice the result (one call:
    5.5 times)."""
    print("seed 4")
    x = (np.random.default_rng(4).normal(size=120 * 16000) * 0.2).astype(np.float32)
    sf.write(tmp_path / "long.wav", x, 16000, subtype="PCM_16")
    tracemalloc.start()
    try:
        audio = load_audio(tmp_path / "long.wav", sr=48000)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert audio.samples.shape == (120 * 48000,)
    assert peak < 2 * audio.samples.nbytes, f"peak {peak / audio.samples.nbytes:.2f} x the samples"
