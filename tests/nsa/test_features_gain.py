"""What front end 2 does to a gain change when the noise floor lies below its minimum floor.

The module docstring says a gain change moves signal and floor together. That holds while the
tracked floor is above ``min_floor_dbfs`` (-70 dBFS) and every mel band is above the pre-log
constant ``floor`` (1e-10); ``test_features.py`` checks it with a floor at about -45 dBFS. Below,
the clamps are absolute levels, so the energy column and the cepstra of quiet frames move with the
gain (diagnosis: ``docs/results/real_voices.md`` "Session 25: L"). These tests document the present
behaviour; they are strict xfails so that a level-independent fix flips them."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.features import mfcc

_SR = 48000


def _voice_over_a_quiet_floor(rng: np.random.Generator) -> np.ndarray:
    """Tone bursts at -10.5 dBFS peak over white noise that reads about -89 dBFS in the band: a clean
    studio take (the default corpus's median quiet is -77 dBFS)."""
    t = np.arange(_SR * 2) / _SR
    tone = np.sin(2 * np.pi * 300 * t) * (np.sin(2 * np.pi * 2 * t) > 0) * 0.3
    return tone + rng.normal(0, 1e-4, t.size)


@pytest.mark.xfail(strict=True, reason="the energy column's floor is clamped at min_floor_dbfs (-70 dBFS), "
                   "an absolute level: below it the column is the band energy in dB above -70 dBFS and "
                   "moves with the gain (+20 dB here -> +4.37 nats)")
def test_energy_column_ignores_a_gain_below_the_minimum_floor(rng: np.random.Generator) -> None:
    x = _voice_over_a_quiet_floor(rng)
    np.testing.assert_allclose(mfcc(x * 10, _SR)[:, 0], mfcc(x, _SR)[:, 0], atol=1e-6)


@pytest.mark.xfail(strict=True, reason="mel band powers are floored at the absolute constant 1e-10 before "
                   "the log: bands of quiet frames below it read the constant, so their cepstra move with "
                   "the gain (up to 20 here)")
def test_cepstra_ignore_a_gain_below_the_band_floor(rng: np.random.Generator) -> None:
    x = _voice_over_a_quiet_floor(rng)
    np.testing.assert_allclose(mfcc(x * 10, _SR)[:, 1:], mfcc(x, _SR)[:, 1:], atol=1e-6)


def test_without_both_clamps_a_gain_moves_nothing(rng: np.random.Generator) -> None:
    """The diagnosis: with neither clamp (``min_floor_dbfs`` -200, ``floor`` 1e-30) the same clip and
    gain agree to rounding, so the two clamps are the whole of the difference."""
    x = _voice_over_a_quiet_floor(rng)
    off = dict(min_floor_dbfs=-200.0, floor=1e-30)
    np.testing.assert_allclose(mfcc(x * 10, _SR, **off), mfcc(x, _SR, **off), atol=1e-9)
