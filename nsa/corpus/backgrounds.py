"""Generated room backgrounds: the sounds the background gate (``nsa.background_gate``) learns
are the room and not one person laughing, crying, sneezing or yawning.

A noise-only clip that starts a detector event (a café's babble rising after a quiet start; a
young floor) is still animated unless something says the event's content is background. These
clips are that content, generated (no recording), each from its own random stream
``np.random.default_rng([seed, KINDS.index(kind), index, BACKGROUND_KEY])``:

* ``babble``: ``nsa.corpus.channel.babble`` with 3-16 talkers (speech-shaped noise, each talker
  amplitude-modulated at 3-6 Hz): the corpus channel's own babble and the bench's babble8/12.
* ``voiced_babble``: 3-10 talkers of ``nsa.corpus.other_sounds``' speech-like syllables (glottal
  pulses through changing vowel formants, consonant noise, pauses), summed at gains 0 to -12 dB,
  each starting at its own time: many pitches at once, the periodicity a single voice lacks.
* ``noise``: stationary coloured noise (-9..+3 dB/octave), half of it with a slow swell (an HVAC,
  0.05-0.5 Hz, up to 6 dB).
* ``hum``: mains at 50 or 60 Hz with 2-6 harmonics of random amplitude and phase, and hiss.
* ``mixture``: two or three of the above at random gains.

Each is generated at ``GEN_SR`` (16 kHz) and passes a random draw of the corpus channel model
(``nsa.corpus.channel``: room, microphone, converter, codec; its own added noise at 5-35 dB under the
background) there, is resampled to the caller's rate, set to an RMS of -70..-20 dBFS (the channel
normalises its peak, a background's level is the room's) and quantised to int16; a ``QUIET_START_P``
share starts with 0.05-0.3 s near silence (-70 dBFS hiss at the caller's rate, the room before the
babble: the young-floor case of docs/results/real_voices.md "Session 31: L"). Why 16 kHz: the front
end reads 100-3800 Hz (config/model.toml), under 16 kHz's Nyquist rate, so a background made there
gives the front end what a 48 kHz one does, and generation and channel cost a third (session 33).
"""

from __future__ import annotations

import numpy as np
from scipy.fft import next_fast_len

# (the channel model and the talkers are imported where used: they load scipy.signal, and every replay, live and
# synth reads BACKGROUND_KEY for the gate's cache path; nsa synth imports no scipy.signal, test_offline_speed)

KINDS: tuple[str, ...] = ("babble", "voiced_babble", "noise", "hum", "mixture")
BACKGROUND_KEY = 0xBA67  # keeps these streams apart from every other generator's (0xBA66: session 32's gate)
LEVEL_DBFS = (-70.0, -20.0)
SECONDS = (3.0, 8.0)
GEN_SR = 16000  # generated (and through the channel) at this rate, then resampled (module docstring)
QUIET_START_P = 0.3
QUIET_START_S = (0.05, 0.3)
QUIET_DBFS = -70.0


def voiced_babble(n: int, sr: int, rng: np.random.Generator, talkers: int | None = None) -> np.ndarray:
    """``talkers`` (default 3-10) speech-like talkers (``other_sounds``' babble) summed at gains of
    0 to -12 dB, each from its own start in the first second (so their syllables never line up)."""
    from nsa.corpus.other_sounds import _babble

    k = int(talkers or rng.integers(3, 11))
    out = np.zeros(n)
    for _ in range(k):
        shift = int(rng.uniform(0.0, 1.0) * sr)
        v = _babble(n + shift, sr, rng)[shift:]
        out += v / (np.sqrt(np.mean(v ** 2)) + 1e-12) * 10 ** (rng.uniform(-12.0, 0.0) / 20)
    return out


def _coloured(n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    X = np.fft.rfft(rng.standard_normal(n))
    f = np.maximum(np.fft.rfftfreq(n, 1.0 / sr), 20.0)
    X *= (f / 1000.0) ** (rng.uniform(-9.0, 3.0) / (20 * np.log10(2)))
    x = np.fft.irfft(X, n)
    if rng.random() < 0.5:  # a slow swell (ventilation), up to 6 dB
        t = np.arange(n) / sr
        x *= 10 ** (rng.uniform(0, 6) / 20 * 0.5 * (1 + np.sin(2 * np.pi * rng.uniform(0.05, 0.5) * t
                                                                  + rng.uniform(0, 2 * np.pi))))
    return x


def _hum(n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    f0 = 50.0 if rng.random() < 0.5 else 60.0
    t = np.arange(n) / sr
    h = sum(rng.uniform(0.1, 1.0) * np.sin(2 * np.pi * f0 * k * t + rng.uniform(0, 2 * np.pi))
            for k in range(1, int(rng.integers(3, 8))))
    h = h / np.std(h)
    return h + 10 ** (rng.uniform(-40, -20) / 20) * rng.standard_normal(n)


def _one(kind: str, n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    from nsa.corpus.channel import babble

    if kind == "babble":
        return babble(n, sr, rng, talkers=int(rng.integers(3, 17)))
    if kind == "voiced_babble":
        return voiced_babble(n, sr, rng)
    if kind == "noise":
        return _coloured(n, sr, rng)
    if kind == "hum":
        return _hum(n, sr, rng)
    parts = rng.choice(["babble", "voiced_babble", "noise", "hum"], size=int(rng.integers(2, 4)), replace=False)
    out = np.zeros(n)
    for p in parts:
        v = _one(str(p), n, sr, rng)
        out += v / (np.sqrt(np.mean(v ** 2)) + 1e-12) * 10 ** (rng.uniform(-15.0, 0.0) / 20)
    return out


def background(kind: str, seed: int, index: int, sr: int = 48000,
               seconds: tuple[float, float] = SECONDS) -> np.ndarray:
    """One background clip (float64 at ``sr``, int16-quantised, ``seconds`` long) of ``kind``
    (module docstring); the same (kind, seed, index, seconds) gives the same clip."""
    from dataclasses import replace

    from nsa.corpus.channel import CHANNEL_RANGES, apply_channel, draw_channel
    from nsa.io.audio import resample

    if kind not in KINDS:
        raise ValueError(f"unknown background kind {kind!r}; expected one of {KINDS}")
    rng = np.random.default_rng([int(seed), KINDS.index(kind), int(index), BACKGROUND_KEY])
    gen = min(GEN_SR, int(sr))
    n = next_fast_len(int(rng.uniform(*seconds) * gen), real=True)  # the channel's FFTs are slow at other lengths
    x = _one(kind, n, gen, rng)
    ch = draw_channel(rng, CHANNEL_RANGES)
    if ch.sample_rate is not None and ch.sample_rate >= gen:  # a converter at or above the generation rate cuts nothing
        ch = replace(ch, sample_rate=None)
    if ch.codec_lowpass_hz is not None and ch.codec_lowpass_hz >= 0.45 * gen:
        ch = replace(ch, codec_lowpass_hz=None)
    x = np.asarray(apply_channel(x / (np.abs(x).max() or 1.0) * 0.5, gen, ch, rng), dtype=np.float64)
    x = np.asarray(resample(x, gen, int(sr)), dtype=np.float64)
    x = x / (np.sqrt(np.mean(x ** 2)) or 1.0) * 10 ** (rng.uniform(*LEVEL_DBFS) / 20)
    if rng.random() < QUIET_START_P:
        q = int(rng.uniform(*QUIET_START_S) * sr)
        x[:q] = 10 ** (QUIET_DBFS / 20) * rng.standard_normal(q)
    return np.clip(np.round(x * 32767.0), -32768, 32767) / 32767.0
