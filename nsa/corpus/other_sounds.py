"""Sounds that are none of the four actions, for the classifier's background class ``other``.

An open-set classifier needs to have heard what it must reject: a person coughing, breathing or
snoring, someone talking, music, a knock on the table, the room itself. Each family is a small
physical model, randomised per clip and passed through the corpus channel model
(``nsa.corpus.channel``: room, noise, microphone, converter, codec), so the background class
sounds like the recordings it will meet:

* ``cough``: 1-4 expulsions; each a sharp glottal burst (broadband noise, 2-15 ms attack,
  40-200 ms exponential decay) through a tract resonance, often with a short voiced tail.
* ``breath``: 1-3 inhale/exhale cycles of band-passed turbulence with slow raised-cosine
  envelopes (a sigh: one long exhale, a weak voiced onset falling in pitch).
* ``snore``: low palatal flutter (25-70 Hz pulse trains) on inhalation, formant-filtered, in
  a 2-4 s breathing rhythm.
* ``babble``: speech-like syllables at 3-7 Hz: glottal pulses on a declining f0 with jitter
  through vowel formants that change per syllable, with fricative and plosive noise between.
* ``music``: a melody or hummed tune: harmonic notes (equal temperament, 100-900 Hz, ADSR,
  vibrato), sometimes two voices.
* ``knock``: impulsive transients: knocks (damped low resonant modes), claps (short band-passed
  noise bursts) and clicks, in rhythmic or random sequences.
* ``room``: the room without anyone: coloured stationary noise, mains hum, slow HVAC swells and
  an occasional distant thud.

Every draw comes from ``np.random.default_rng((seed, family, index))``: a clip is reproducible
by itself, and the families do not share random streams.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy.signal import butter, sosfilt

from nsa.corpus.channel import CHANNEL_RANGES, apply_channel, draw_channel
from nsa.corpus.voice import _glottal, _resonators

FAMILIES: tuple[str, ...] = ("cough", "breath", "snore", "babble", "music", "knock", "room")
# The corpus channel, with quieter backgrounds: the clips stand for events a detector caught, so
# most are well above the noise (a 5 dB SNR cough would teach the classifier "noisy = other").
OTHER_CHANNEL = {**CHANNEL_RANGES, "snr_db": (15.0, 45.0)}
_VOWELS = ((730, 1090, 2440), (270, 2290, 3010), (300, 870, 2240), (530, 1840, 2480),
           (570, 840, 2410), (440, 1020, 2240), (660, 1720, 2410))  # F1-F3 (Hz), adult vowels


def _bandpass(x: np.ndarray, lo: float, hi: float, sr: int, order: int = 2) -> np.ndarray:
    hi = min(hi, 0.45 * sr)
    lo = min(lo, 0.5 * hi)
    return sosfilt(butter(order, [lo, hi], "bandpass", fs=sr, output="sos"), x)


def _formant_filter(x: np.ndarray, freqs: Sequence[float], sr: int, bw_scale: float = 1.0) -> np.ndarray:
    """``x`` through a static cascade of resonators at ``freqs`` (the corpus voice's filters)."""
    f = np.asarray(freqs, dtype=float)[None]
    bw = np.array([80.0, 110.0, 160.0, 220.0, 300.0][: f.shape[1]])[None] * bw_scale
    sos = _resonators(np.minimum(f, 0.45 * sr), bw, sr)[0]
    return sosfilt(sos, x)


def _voiced(f0: np.ndarray, sr: int, rng: np.random.Generator, jitter: float = 0.01) -> np.ndarray:
    """Glottal flow derivative on the per-sample f0 contour ``f0`` (Hz), with jitter."""
    f = f0 * (1 + jitter * np.interp(np.arange(len(f0)), np.linspace(0, len(f0), 64),
                                     rng.standard_normal(64)))
    return _glottal(np.cumsum(f) / sr) * (sr / max(float(np.mean(f0)), 1.0) / 20.0)


def _decay_env(n: int, sr: int, attack_s: float, decay_s: float) -> np.ndarray:
    t = np.arange(n) / sr
    return np.minimum(1.0, t / max(attack_s, 1e-4)) * np.exp(-np.maximum(t - attack_s, 0) / decay_s)


def _place(out: np.ndarray, x: np.ndarray, at: int) -> None:
    end = min(len(out), at + len(x))
    if end > at >= 0:
        out[at:end] += x[: end - at]


# --- families ------------------------------------------------------------------------------------
def _cough(n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    out = np.zeros(n)
    t = int(rng.uniform(0.2, 0.8) * sr)
    tract = [rng.uniform(400, 900), rng.uniform(1100, 1900), rng.uniform(2300, 3200)]
    for _ in range(int(rng.integers(1, 5))):
        dur = rng.uniform(0.15, 0.45)
        m = int(dur * sr)
        burst = rng.standard_normal(m) * _decay_env(m, sr, rng.uniform(0.002, 0.015), rng.uniform(0.04, 0.2))
        x = 0.6 * _formant_filter(burst, tract, sr, bw_scale=3.0) + 0.4 * _bandpass(burst, 300, 5000, sr)
        if rng.random() < 0.85:  # the voiced part of most coughs (the glottis closes into it)
            v = _voiced(np.full(m, rng.uniform(110, 350)) * np.linspace(1.0, 0.85, m), sr, rng, 0.03)
            x += rng.uniform(0.5, 2.0) * _formant_filter(v, tract, sr) \
                * _decay_env(m, sr, 0.01, rng.uniform(0.05, 0.2))
        _place(out, x * rng.uniform(0.5, 1.0), t)
        t += m + int(rng.uniform(0.1, 0.6) * sr)
    return out


def _breath(n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    out = np.zeros(n)
    t = int(rng.uniform(0.1, 0.6) * sr)
    sigh = rng.random() < 0.4
    for _ in range(1 if sigh else int(rng.integers(1, 4))):
        for phase, (lo, hi) in (("in", (600, 3500)), ("out", (200, 2000))):
            dur = rng.uniform(0.4, 1.0) if phase == "in" else rng.uniform(0.6, 2.0 if sigh else 1.2)
            m = int(dur * sr)
            env = np.sin(np.pi * np.arange(m) / m) ** rng.uniform(1.0, 3.0)
            x = _bandpass(rng.standard_normal(m), lo * rng.uniform(0.7, 1.3), hi * rng.uniform(0.7, 1.3), sr)
            x *= env * (0.4 if phase == "in" else 1.0)
            if sigh and phase == "out" and rng.random() < 0.6:  # a falling, breathy voiced onset
                f0 = np.linspace(rng.uniform(180, 320), rng.uniform(90, 160), m)
                v = _formant_filter(_voiced(f0, sr, rng, 0.02), _VOWELS[int(rng.integers(len(_VOWELS)))], sr)
                x += 0.3 * v * env * np.exp(-np.arange(m) / (0.3 * sr))
            _place(out, x, t)
            t += m + int(rng.uniform(0.05, 0.4) * sr)
        t += int(rng.uniform(0.2, 1.0) * sr)
    return out


def _snore(n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    out = np.zeros(n)
    t = int(rng.uniform(0.1, 0.5) * sr)
    period = rng.uniform(2.0, 4.0)
    tract = [rng.uniform(300, 600), rng.uniform(900, 1400), rng.uniform(2000, 2800)]
    while t < n:
        m = int(rng.uniform(0.7, 1.8) * sr)
        rate = rng.uniform(25, 70) * np.linspace(1.0, rng.uniform(0.8, 1.2), m)
        flutter = _voiced(rate, sr, rng, 0.08) + 0.3 * rng.standard_normal(m) * 0.05
        env = np.sin(np.pi * np.arange(m) / m) ** 1.5
        x = _formant_filter(flutter, tract, sr, bw_scale=2.0) * env
        x += 0.15 * _bandpass(rng.standard_normal(m), 300, 2500, sr) * env  # the airflow
        _place(out, x, t)
        t += int(period * sr * rng.uniform(0.9, 1.1))
    return out


def _babble(n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    out = np.zeros(n)
    t = int(rng.uniform(0.1, 0.5) * sr)
    f0_base = rng.uniform(90, 250)
    k = rng.uniform(0.85, 1.2)  # vocal-tract length scale
    while t < n - int(0.2 * sr):
        m = int(sr / rng.uniform(3.0, 7.0))
        if rng.random() < 0.7:  # an onset consonant: fricative or plosive noise
            c = int(rng.uniform(0.02, 0.08) * sr)
            noise = _bandpass(rng.standard_normal(c), rng.uniform(1500, 3000), 7000, sr)
            _place(out, 0.3 * noise * np.hanning(c), t)
            t += c
        frac = t / n
        f0 = f0_base * (1.1 - 0.25 * frac) * (1 + 0.1 * np.sin(np.linspace(0, np.pi, m)) * rng.uniform(-1, 1))
        vowel = [f * k for f in _VOWELS[int(rng.integers(len(_VOWELS)))]]
        v = _formant_filter(_voiced(f0, sr, rng, 0.015), vowel, sr) * np.hanning(m)
        _place(out, v * rng.uniform(0.5, 1.0), t)
        t += m
        if rng.random() < 0.15:  # a pause between phrases
            t += int(rng.uniform(0.15, 0.5) * sr)
    return out


def _music(n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    out = np.zeros(n)
    voices = 1 if rng.random() < 0.6 else 2
    hummed = rng.random() < 0.35
    for v in range(voices):
        t = int(rng.uniform(0.1, 0.4) * sr)
        note = int(rng.integers(-12, 12)) + 12 * v
        while t < n:
            m = int(rng.uniform(0.15, 0.6) * sr)
            f = 261.6 * 2 ** ((note + int(rng.choice([-5, -3, -2, 0, 2, 3, 4, 5, 7]))) / 12)
            f = float(np.clip(f, 100, 900))
            tt = np.arange(m) / sr
            vib = 1 + 0.006 * np.sin(2 * np.pi * rng.uniform(4, 7) * tt)
            adsr = np.minimum(1.0, tt / 0.02) * np.exp(-tt / rng.uniform(0.2, 1.5))
            if hummed:  # a hummed tune: the voice source through a nasal murmur
                x = _formant_filter(_voiced(f * vib, sr, rng, 0.005), (250, 1200, 2500), sr)
            else:
                phase = 2 * np.pi * np.cumsum(f * vib) / sr
                x = np.sum([rng.uniform(0.3, 1.0) / h * np.sin(h * phase) for h in range(1, int(rng.integers(2, 8)))],
                           axis=0)
            _place(out, 0.5 * x * adsr, t)
            t += m
    return out


def _knock(n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    out = np.zeros(n)
    kind = rng.choice(["knock", "clap", "click", "mixed"])
    rhythmic = rng.random() < 0.5
    gap = rng.uniform(0.12, 0.5)
    t = int(rng.uniform(0.1, 0.6) * sr)
    while t < n:
        k = kind if kind != "mixed" else rng.choice(["knock", "clap", "click"])
        if k == "knock":
            m = int(0.15 * sr)
            tt = np.arange(m) / sr
            x = 0.5 * rng.standard_normal(m) * np.exp(-tt / 0.003)  # the contact, then the wood's modes
            for _ in range(int(rng.integers(2, 5))):
                x = x + np.sin(2 * np.pi * rng.uniform(80, 700) * tt) * np.exp(-tt / rng.uniform(0.01, 0.06))
        elif k == "clap":
            m = int(rng.uniform(0.02, 0.06) * sr)
            x = _bandpass(rng.standard_normal(m), 700, 3500, sr) * _decay_env(m, sr, 0.001, rng.uniform(0.005, 0.02))
        else:
            m = int(0.01 * sr)
            x = _bandpass(rng.standard_normal(m), 1000, 6000, sr) * _decay_env(m, sr, 0.0002, 0.002)
        _place(out, x * rng.uniform(0.4, 1.0), t)
        t += int(sr * (gap * rng.uniform(0.9, 1.1) if rhythmic else rng.uniform(0.08, 0.8)))
    return out


def _room(n: int, sr: int, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(n) / sr
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.maximum(np.fft.rfftfreq(n, 1.0 / sr), 20.0)
    spec *= (f / 1000.0) ** (rng.uniform(-6.0, 0.0) / 6.02)
    x = np.fft.irfft(spec, n=n)
    x /= np.std(x) + 1e-12
    swell = 1 + rng.uniform(0.0, 0.6) * np.sin(2 * np.pi * rng.uniform(0.1, 0.5) * t + rng.uniform(0, 6.3))
    x *= swell
    if rng.random() < 0.5:  # mains hum and its harmonics
        mains = rng.choice([50.0, 60.0])
        x += rng.uniform(0.2, 1.0) * sum(np.sin(2 * np.pi * h * mains * t) / h for h in (1, 2, 3, 5))
    if rng.random() < 0.4:  # a distant door or footstep
        m = int(0.3 * sr)
        tt = np.arange(m) / sr
        thud = np.sin(2 * np.pi * rng.uniform(40, 120) * tt) * np.exp(-tt / 0.05) * rng.uniform(2, 6)
        _place(x, thud, int(rng.uniform(0.2, 0.8) * n))
    return x


_MAKERS: dict[str, Callable[[int, int, np.random.Generator], np.ndarray]] = {
    "cough": _cough, "breath": _breath, "snore": _snore, "babble": _babble,
    "music": _music, "knock": _knock, "room": _room}


def generate(family: str, seed: int = 0, index: int = 0, sr: int = 48000,
             channel: bool = True) -> np.ndarray:
    """One clip (float32 mono at ``sr``, 2-6 s) of ``family``; the same (seed, family, index)
    gives the same clip. ``channel``: through a random draw of the corpus channel model (which,
    like the corpus, works at 48 kHz)."""
    if family not in _MAKERS:
        raise ValueError(f"unknown family {family!r}; expected one of {FAMILIES}")
    rng = np.random.default_rng((int(seed), FAMILIES.index(family), int(index)))
    n = int(rng.uniform(2.0, 6.0) * sr)
    x = _MAKERS[family](n, sr, rng)
    x = x / (np.abs(x).max() or 1.0) * 10 ** (rng.uniform(-20.0, -3.0) / 20)
    x = x + 3e-4 * rng.standard_normal(n)  # the recording's own floor (about -70 dBFS)
    if channel:
        return apply_channel(x, sr, draw_channel(rng, OTHER_CHANNEL), rng)
    return x.astype(np.float32)


def other_sounds(n_per_family: int, seed: int = 0, families: Sequence[str] = FAMILIES,
                 sr: int = 48000, channel: bool = True) -> list[tuple[str, np.ndarray]]:
    """``n_per_family`` clips of each of ``families``, as (family, samples)."""
    return [(fam, generate(fam, seed, i, sr, channel)) for fam in families for i in range(n_per_family)]
