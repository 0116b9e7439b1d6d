"""A gain change when the noise floor lies below front end 2's minimum floor.

Front end 2 as first shipped (``floors = "absolute"``) moves signal and floor together only while
the tracked floor is above ``min_floor_dbfs`` (-70 dBFS) and every mel band is above the pre-log
constant ``floor`` (1e-10). Below, the clamps are absolute levels, so the energy column and the
cepstra of quiet frames move with the gain (diagnosis: ``docs/results/real_voices.md`` "Session 25:
L"). The default since session 27 (``"relative-gated"``) has neither clamp on a recording with no
digital silence (these two were strict xfails until then)."""

from __future__ import annotations

import numpy as np
from nsa.features import mfcc

_SR = 48000


def _voice_over_a_quiet_floor(rng: np.random.Generator) -> np.ndarray:
    """Tone bursts at -10.5 dBFS peak over white noise that reads about -89 dBFS in the band: a clean
    studio take (the default corpus's median quiet is -77 dBFS)."""
    t = np.arange(_SR * 2) / _SR
    tone = np.sin(2 * np.pi * 300 * t) * (np.sin(2 * np.pi * 2 * t) > 0) * 0.3
    return tone + rng.normal(0, 1e-4, t.size)


def test_energy_column_ignores_a_gain_below_the_minimum_floor(rng: np.random.Generator) -> None:
    x = _voice_over_a_quiet_floor(rng)
    np.testing.assert_allclose(mfcc(x * 10, _SR)[:, 0], mfcc(x, _SR)[:, 0], atol=1e-6)


def test_cepstra_ignore_a_gain_below_the_band_floor(rng: np.random.Generator) -> None:
    x = _voice_over_a_quiet_floor(rng)
    np.testing.assert_allclose(mfcc(x * 10, _SR)[:, 1:], mfcc(x, _SR)[:, 1:], atol=1e-6)


def test_front_end_2_as_first_shipped_moves_with_the_gain(rng: np.random.Generator) -> None:
    """What the two tests above failed on before session 27, and what a model file without the
    ``floors`` option still computes: the -70 dBFS minimum floor moves the energy column (+20 dB ->
    +4.37 nats here) and the 1e-10 band floor the cepstra (up to 20)."""
    x = _voice_over_a_quiet_floor(rng)
    a, b = mfcc(x, _SR, floors="absolute"), mfcc(x * 10, _SR, floors="absolute")
    assert np.abs(b[:, 0] - a[:, 0]).max() > 4.0 and np.abs(b[:, 1:] - a[:, 1:]).max() > 10.0


def test_without_both_clamps_a_gain_moves_nothing(rng: np.random.Generator) -> None:
    """The diagnosis: with neither clamp (``min_floor_dbfs`` -200, ``floor`` 1e-30) the same clip and
    gain agree to rounding, so the two clamps are the whole of the difference."""
    x = _voice_over_a_quiet_floor(rng)
    off = dict(min_floor_dbfs=-200.0, floor=1e-30, floors="absolute")
    np.testing.assert_allclose(mfcc(x * 10, _SR, **off), mfcc(x, _SR, **off), atol=1e-9)
