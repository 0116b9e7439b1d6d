"""The front end's enhancement stage (``denoise``, ``dereverb_rt60``; ``nsa.features.Enhancer``):
a reverberant tail after a burst is taken down while the burst stays, stationary noise moves a
speech-like signal's cepstra less, gain independence, streaming == batch, off == the plain front
end bit for bit. What it does to the bank and the face: docs/results/channel_invariance.md."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import fftconvolve, lfilter

from nsa.errors import InputError
from nsa.features import MfccConfig, StreamingMfcc, front_end_record, mfcc

SR = 48000
_DB = 10 / np.log(10)


def _burst(seconds: float = 0.3) -> np.ndarray:
    """A harmonic tone burst (220 Hz and five overtones, 10 ms ramps) between 0.5 s of silence
    before and 1 s after."""
    t = np.arange(int(seconds * SR)) / SR
    tone = sum(np.sin(2 * np.pi * f * t) / k for k, f in enumerate((220, 440, 660, 880, 1320, 1760), 1))
    tone = 0.1 * tone * np.minimum(1, np.minimum(t, t[-1] - t) / 0.01)
    return np.concatenate([np.zeros(SR // 2), tone, np.zeros(SR)])


def _room(rt60: float, rng: np.random.Generator) -> np.ndarray:
    """The direct sound and an exponentially decaying diffuse tail of that RT60."""
    n = int(rt60 * SR)
    h = rng.standard_normal(n) * np.exp(-3 * np.log(10) * np.arange(n) / SR / rt60) * 0.05
    h[0] = 1.0
    return h


def _energy_db(x: np.ndarray, **opts) -> np.ndarray:
    return mfcc(x, SR, raw=True, energy="absolute", **opts)[:, 0] * _DB


@settings(derandomize=True, max_examples=6, deadline=None)
@given(rt60=st.floats(0.3, 0.8))
def test_dereverb_takes_the_tail_down_and_leaves_the_burst(rt60: float) -> None:
    """A burst in a room of RT60 0.3-0.8 s, the stage set for a 0.5 s room: the tail 0.1-0.4 s
    after the burst falls by >= 5 dB (measured 6.7-9.5 dB; the -10 dB floor bounds it), the burst
    itself moves < 1 dB, its first 50 ms (direct sound only: nothing is predicted before Td)
    < 0.1 dB; the dry burst (no room) also < 1 dB."""
    rng = np.random.default_rng(int(rt60 * 1000))
    print(f"[seed] {int(rt60 * 1000)}")
    x = _burst()
    y = fftconvolve(x, _room(rt60, rng))[: len(x)] + rng.normal(0, 1e-5, len(x))
    on = dict(dereverb_rt60=0.5)
    b0, b1 = 30, 48  # the burst's frames (0.5-0.8 s)
    off_e, on_e = _energy_db(y), _energy_db(y, **on)
    tail = slice(b1 + 6, b1 + 24)
    drop = off_e[tail].mean() - on_e[tail].mean()
    print(f"RT60 {rt60:.2f}: tail -{drop:.1f} dB, burst {on_e[b0 + 1:b1 - 1].mean() - off_e[b0 + 1:b1 - 1].mean():+.2f} dB")
    assert drop >= 5.0
    assert abs(on_e[b0 + 1:b1 - 1].mean() - off_e[b0 + 1:b1 - 1].mean()) < 1.0
    assert abs(on_e[b0 + 1:b0 + 4].mean() - off_e[b0 + 1:b0 + 4].mean()) < 0.1
    dry = x + rng.normal(0, 1e-5, len(x))
    assert abs(_energy_db(dry, **on)[b0 + 1:b1 - 1].mean() - _energy_db(dry)[b0 + 1:b1 - 1].mean()) < 1.0


def _speech_like(rng: np.random.Generator, seconds: float = 3.0) -> np.ndarray:
    """Voiced syllables: a 150-250 Hz glottal-like pulse train through two resonances, four
    syllables a second, with pauses between them (the front end's 'active' and 'quiet' frames)."""
    n = int(seconds * SR)
    t = np.arange(n) / SR
    f0 = 200 + 50 * np.sin(2 * np.pi * 0.7 * t)
    pulses = (np.diff(np.floor(np.cumsum(f0) / SR), prepend=0) > 0).astype(float)
    voiced = pulses
    for fc, bw in ((700, 120), (1800, 200)):  # formant-like resonances
        r = np.exp(-np.pi * bw / SR)
        voiced = voiced + lfilter([1.0], [1.0, -2 * r * np.cos(2 * np.pi * fc / SR), r * r], pulses)
    env = np.clip(np.sin(2 * np.pi * 2 * t), 0, None) ** 2 * (rng.uniform(0.5, 1.0, int(seconds * 4) + 1)[(t * 4).astype(int)])
    return 0.3 * voiced * env / np.abs(voiced).max()


@pytest.mark.parametrize("snr_db, most", [(20.0, 0.7), (10.0, 0.85)])
def test_denoise_brings_the_energy_column_back(snr_db: float, most: float, rng: np.random.Generator) -> None:
    """Stationary white noise at 20 and 10 dB SNR: the noise floor rises by the noise, so the plain
    front end's energy column (band energy over the tracked floor) of a speech-like signal reads
    the SNR, not the voice; with ``denoise`` its RMS change from the clean signal's is at most
    0.7 (20 dB) / 0.85 (10 dB) of the plain front end's (measured 4.6 against 9.4 dB, 11.2
    against 15.5 dB).
    The active frames' c1-c12 are printed, not asserted: on this signal and on corpus takes under
    pink noise the stage does not bring them nearer (docs/results/channel_invariance.md)."""
    x = _speech_like(rng)
    p = np.mean(x[np.abs(x) > 0.01 * np.abs(x).max()] ** 2)
    noise = rng.normal(0, np.sqrt(p * 10 ** (-snr_db / 10)), x.size)
    act = _energy_db(x) - _energy_db(noise) > 0  # where the voice is above the noise
    err = {}
    for name, opts in (("off", {}), ("denoise", dict(denoise=2.0))):
        ref, A = mfcc(x, SR, raw=True, **opts), mfcc(x + noise, SR, raw=True, **opts)
        err[name, "energy dB"] = float(np.sqrt(np.mean((A[:, 0] - ref[:, 0]) ** 2)) * _DB)
        err[name, "active c1-c12"] = float(np.sqrt(np.mean((A[act, 1:] - ref[act, 1:]) ** 2)))
    print(f"SNR {snr_db:g} dB, RMS change from the clean signal: {err}")
    assert err["denoise", "energy dB"] < most * err["off", "energy dB"]


def test_enhancement_is_gain_independent_and_off_is_the_plain_front_end(rng: np.random.Generator) -> None:
    x = _speech_like(rng) + rng.normal(0, 0.03, int(3.0 * SR))
    on = dict(denoise=2.0, dereverb_rt60=0.5)
    # the cepstra (column 0 meets the -70 dBFS minimum floor at the lower gain) at +10 dB: no band
    # at either gain reaches the -100 dB floor before the log, where gain independence ends
    np.testing.assert_allclose(mfcc(x, SR, **on)[:, 1:], mfcc(np.sqrt(10) * x, SR, **on)[:, 1:], atol=1e-8)
    np.testing.assert_array_equal(mfcc(x, SR, denoise=0.0, dereverb_rt60=0.0), mfcc(x, SR))
    assert np.isfinite(mfcc(np.zeros(4800), SR, **on)).all()
    # off: the record (and so every cache key and model file) is what it was before the stage
    assert "denoise" not in front_end_record(MfccConfig())
    assert front_end_record(MfccConfig(denoise=2.0))["denoise"] == 2.0


@settings(derandomize=True, max_examples=25, deadline=None)
@given(blocks=st.lists(st.integers(1, 4000), min_size=1, max_size=25),
       opts=st.sampled_from([dict(denoise=2.0), dict(dereverb_rt60=0.5), dict(denoise=1.0, dereverb_rt60=0.8,
                                                                             enhance_floor_db=20.0)]),
       sr=st.sampled_from([48000, 16000, 44100]))
def test_enhanced_streaming_equals_batch(blocks: list[int], opts: dict, sr: int) -> None:
    rng = np.random.default_rng(sum(blocks) + sr)
    x = rng.normal(0, 0.1, sum(blocks)) * np.repeat(rng.uniform(0, 1, len(blocks)) > 0.5, blocks)
    x += rng.normal(0, 0.002, x.size)
    batch = mfcc(x, sr, 60, raw=True, floor_window_s=0.2, **opts)
    s = StreamingMfcc(sr, 60, normalise=False, floor_window_s=0.2, **opts)
    stream = np.concatenate([s.push(x[i - n:i]) for n, i in zip(blocks, np.cumsum(blocks))] + [s.flush()])
    assert stream.shape == batch.shape
    np.testing.assert_allclose(stream, batch, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("key", ["denoise", "dereverb_rt60", "enhance_floor_db"])
def test_bad_enhancement_settings_are_refused(key: str) -> None:
    with pytest.raises(InputError, match=key):
        MfccConfig.from_mapping({key: -1.0})
