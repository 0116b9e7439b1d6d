"""tools/spectral_dynamics.py's probes through the real front end (docs/results/spectral_dynamics.md):
the mechanisms its diagnosis rests on, measured on synthetic sound only."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nsa.classify import default_features


@pytest.fixture(scope="module")
def sd() -> Any:
    path = Path(__file__).resolve().parents[2] / "tools" / "spectral_dynamics.py"
    spec = importlib.util.spec_from_file_location("spectral_dynamics", path)
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


def _table(sd: Any, sound: np.ndarray, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return sd.pair_table(sd._frame(sound, rng), sd.SR, default_features())


def test_jumping_high_f0_changes_faster_than_a_steady_low_one_and_is_voiced(sd: Any,
                                                                           rng: np.random.Generator) -> None:
    steady = _table(sd, sd.harmonic_vowel(np.full(sd.SR, 120.0)), rng)
    jumping = _table(sd, sd.harmonic_vowel(sd.f0_calls(rng, 300.0, 600.0, dur=1.0)), rng)
    print(f"dc steady 120 Hz {steady['dc'].mean():.2f}, jumping 300-600 Hz {jumping['dc'].mean():.2f}")
    assert jumping["dc"].mean() > 3 * steady["dc"].mean()
    assert steady["voiced"].mean() > 0.95 and jumping["voiced"].mean() > 0.6
    assert np.nanmedian(steady["f0"]) == pytest.approx(120.0, rel=0.03)
    assert 300.0 <= np.nanmedian(jumping["f0"]) <= 600.0


def test_stationary_noise_is_lag_flat_and_unvoiced_a_moving_envelope_is_not(sd: Any, rng: np.random.Generator) -> None:
    """The diagnosis's key contrast: frames of stationary noise are independent draws (|c(t+k) - c(t)|
    the same at every lag k, and not called voiced although its formants ring), a formant walk
    adds change that grows with the lag."""
    noise = _table(sd, sd._formants(rng.normal(size=sd.SR)), rng)
    walk = _table(sd, sd.moving_formant_noise(rng, 0.1, dur=1.0), rng)
    n1, n2, n4, _ = noise["lag_dc"][0]
    w1, _, w4, _ = walk["lag_dc"][0]
    print(f"lags 1/2/4 noise {n1:.2f} {n2:.2f} {n4:.2f}; walk {w1:.2f} .. {w4:.2f}")
    assert noise["voiced"].mean() < 0.1
    assert abs(n4 / n1 - 1) < 0.1 and abs(n2 / n1 - 1) < 0.1
    assert w1 > n1 and w4 > 1.15 * w1


def test_cepstral_peak_prominence_orders_clean_rough_and_noise(sd: Any, rng: np.random.Generator) -> None:
    """A clean vowel's harmonic comb is deeper than a rough one's (6 % jitter, 15 % shimmer), and
    both deeper than noise's: the measure that tells the world's voiced frames from real ones."""
    n = sd.SR

    def cpp(x: np.ndarray) -> float:
        y = sd._frame(x, rng)
        c = sd.frame_cpp(y, sd.SR, sd.FPS, int(len(y) * sd.FPS / sd.SR))
        return float(np.median(c[int(0.6 * sd.FPS):-int(0.6 * sd.FPS)]))

    clean = cpp(sd.rough_vowel(rng, 300.0, 0.005, 0.03, dur=1.0))
    rough = cpp(sd.rough_vowel(rng, 300.0, 0.06, 0.15, dur=1.0))
    noise = cpp(sd._formants(rng.normal(size=n)))
    print(f"cpp clean {clean:.2f} rough {rough:.2f} noise {noise:.2f}")
    assert clean > 1.5 * rough and rough > noise
