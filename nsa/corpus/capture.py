"""What a phone's voice capture does to a sound before it is stored: automatic gain control, noise
suppression and a voice-note codec (``Capture``: the odds of each, per channelled take).

Phones and WebRTC voice apps run a *dynamic* gain (WebRTC's legacy AGC, "AGC1", in its
``kAgcModeAdaptiveDigital`` mode, is what Android's ``AutomaticGainControl`` and WebRTC clients
run; docs/CORPUS.md, "Automatic gain control"). Under it a quiet inspiration or sob is lifted
towards the voiced part's level, which a static gain (``nsa.corpus.channel``'s ``peak_dbfs``)
cannot do to a level-independent front end. The model, from WebRTC's
``modules/audio_processing/agc/legacy/{gain_control.h,digital_agc.cc}`` and ``agc2/agc2_common.h``:

* the adaptive stage moves the gain slowly (AGC2 documents at most 3-6 dB/s), so over one take it
  is a constant: the take's loudest 1 ms peak is brought to the target level;
* the digital compression stage: per 1 ms subframe the peak level, an envelope with an
  instantaneous attack and an exponential release (digital_agc.cc's fast follower decays with a
  time constant of ~65 ms, its slow one ~1 s while speech is heard), and a static curve of
  compression ratio 3 (``kCompRatio``) whose gain is at most the compression gain
  (``compressionGaindB``, default 9 dB) at low levels, 0 dB at the target
  (``targetLevelDbfs``, default 3, i.e. -3 dBFS) and the limiter above it (``limiterEnable``,
  default on); the gain is interpolated linearly between subframes, as WebRTC's is.

Not modelled: AGC1's low-level gate (it lowers the extra gain by at most ~30 % when its VAD hears
no speech) and AGC2's -50 dBFS output-noise cap. Ranges: ``AGC_RANGES``.

Noise suppression (``noise_suppress``), from WebRTC's ``modules/audio_processing/ns``
(``quantile_noise_estimator.cc``, ``wiener_filter.cc``, ``suppression_params.cc``, ``ns_common.h``):
10 ms frames; per frequency bin the noise is the 25 % quantile of the magnitude over the last
200 frames (2 s; the quantile estimator's +0.25/-0.75 steps, ``kLongStartupPhaseBlocks``), its
estimate renewed every 200/3 frames (three staggered estimates) and every frame during start-up;
the gain is the decision-directed Wiener filter, ``snr = 0.98 * prev + 0.02 * max(S/N - 1, 0)``,
``clamp(snr / (over + snr), min_gain, 1)``, at one of the four suppression levels (6, 12, 18,
21 dB: ``NS_LEVELS``). Not modelled: its speech-probability model (which speeds the noise update
in frames it calls noise), the attenuation adjustment and the start-up blend. A long steady breath
is what such a suppressor learns as noise.

The voice-note codec (``opus_roundtrip``): the finished take encoded as Opus (RFC 6716; libopus
through ffmpeg, ``-application voip``, its SILK linear-prediction layer at these rates) and
decoded back, at a bitrate around RFC 7587's 16-20 kbit/s for wideband speech (``OPUS_RANGES``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

AGC_VERSION = 1  # bump whenever agc() or the draw would change a take
NS_VERSION = 1  # likewise noise_suppress()
OPUS_VERSION = 1  # likewise opus_roundtrip()
AGC_RATIO = 3.0  # digital_agc.cc's kCompRatio
AGC_BLOCK_S = 0.001  # digital_agc.cc's subframe: one gain per ms
# The documented draw (docs/CORPUS.md): the share of takes captured with AGC (no source: even
# odds), the target (AGC1's default -3 dBFS; AGC2 keeps 5-6 dB of headroom), the compression
# gain (AGC1's default 9 dB, +-3 dB), the envelope's release time constant (log-uniform between
# AGC1's fast and slow followers).
AGC_RANGES: dict[str, Any] = {
    "p_agc": 0.5, "agc_target_dbfs": (-9.0, -3.0), "agc_gain_db": (6.0, 12.0), "agc_release_s": (0.065, 1.0),
}


def draw_agc(rng: np.random.Generator, ranges: dict[str, Any] = AGC_RANGES) -> dict[str, float]:
    """The AGC fields of a ``nsa.corpus.channel.Channel`` (empty: no AGC on this take). Always
    four draws, so a take's parameters do not depend on ``p_agc``: at p_agc 1 every take gets the
    AGC that the takes drawn at a lower p_agc got."""
    r = ranges
    u = float(rng.random())
    target = float(rng.uniform(*r["agc_target_dbfs"]))
    gain = float(rng.uniform(*r["agc_gain_db"]))
    lo, hi = r["agc_release_s"]
    release = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    if u >= r["p_agc"]:
        return {}
    return {"agc_target_dbfs": target, "agc_gain_db": gain, "agc_release_s": release}


def agc_gain_db(level_dbfs: np.ndarray, target_dbfs: float, gain_db: float, ratio: float = AGC_RATIO) -> np.ndarray:
    """The compression stage's static curve: at most ``gain_db`` at low levels, 0 at the target,
    the output rising 1/``ratio`` dB per input dB in between, and the limiter (output held at the
    target) above it."""
    lv = np.asarray(level_dbfs, dtype=float)
    below = np.minimum(gain_db, (target_dbfs - lv) * (1.0 - 1.0 / ratio))
    return np.where(lv > target_dbfs, target_dbfs - lv, below)


def agc(x: np.ndarray, sr: int, target_dbfs: float, gain_db: float, release_s: float,
        ratio: float = AGC_RATIO) -> np.ndarray:
    """``x`` (mono at ``sr``) through the AGC (module docstring); same length. Digital silence
    stays silent (a gain multiplies)."""
    y = np.asarray(x, dtype=np.float64)
    if y.size == 0:
        return y.copy()
    b = max(1, int(round(AGC_BLOCK_S * sr)))
    m = -(-len(y) // b)
    pad = np.zeros(m * b)
    pad[: len(y)] = np.abs(y)
    peak = pad.reshape(m, b).max(axis=1)
    top = float(peak.max())
    if top <= 0.0:
        return y.copy()
    pre = 10 ** (target_dbfs / 20) / top  # the adaptive stage, constant over the take
    decay = float(np.exp(-(b / sr) / release_s))
    env = np.empty(m)
    e = 0.0
    for k, p in enumerate(peak * pre):  # instantaneous attack, exponential release
        e = p if p > e else e * decay
        env[k] = e
    g = 10 ** (agc_gain_db(20 * np.log10(np.maximum(env, 1e-12)), target_dbfs, gain_db, ratio) / 20)
    centres = (np.arange(m) + 0.5) * b
    return y * pre * np.interp(np.arange(len(y)), centres, g)


# suppression_params.cc: (over-subtraction factor, minimum attenuating gain) of k6dB, k12dB (the
# APM's default kModerate), k18dB, k21dB; drawn with equal odds.
NS_LEVELS: tuple[tuple[float, float], ...] = ((1.0, 0.5), (1.0, 0.25), (1.1, 0.125), (1.25, 0.09))
NS_RANGES: dict[str, Any] = {"p_ns": 0.5}  # the share of takes (no source: even odds)
NS_FRAME_S = 0.01  # ns_common.h's kNsFrameSize (160 at 16 kHz)
NS_WINDOW_FRAMES = 200  # kLongStartupPhaseBlocks: the quantile's memory
NS_QUANTILE = 0.25  # the estimator's +0.25 / -0.75 steps settle at the 25 % quantile
NS_SIMULT = 3  # kSimult staggered estimates: one is returned every 200/3 frames


def draw_ns(rng: np.random.Generator, ranges: dict[str, Any] = NS_RANGES) -> dict[str, float]:
    """The noise-suppression fields of a ``Channel`` (empty: none), two draws whatever the odds."""
    u = float(rng.random())
    over, floor = NS_LEVELS[int(rng.integers(len(NS_LEVELS)))]
    if u >= ranges["p_ns"]:
        return {}
    return {"ns_over_subtraction": over, "ns_min_gain": floor}


def _noise_spectrum(mag: np.ndarray) -> np.ndarray:
    """Per frame and bin, the quantile noise estimate (module docstring) of magnitudes ``mag``
    (frames x bins)."""
    T = len(mag)
    noise = np.empty_like(mag)
    every = NS_WINDOW_FRAMES // NS_SIMULT
    current = None
    for t in range(T):
        if t < NS_WINDOW_FRAMES or (t - NS_WINDOW_FRAMES) % every == 0 or current is None:
            current = np.quantile(mag[max(0, t - NS_WINDOW_FRAMES + 1):t + 1], NS_QUANTILE, axis=0)
        noise[t] = current
    return noise


def noise_suppress(x: np.ndarray, sr: int, over_subtraction: float, min_gain: float) -> np.ndarray:
    """``x`` (mono at ``sr``) through the noise suppressor (module docstring); same length."""
    y = np.asarray(x, dtype=np.float64)
    hop = max(1, int(round(NS_FRAME_S * sr)))
    if y.size == 0:
        return y.copy()
    win = 2 * hop
    w = np.sqrt(np.hanning(win + 1)[:win])  # sqrt-Hann at 50 % overlap: analysis x synthesis sums to 1
    n = -(-len(y) // hop) + 1
    pad = np.zeros((n + 1) * hop)
    pad[hop:hop + len(y)] = y
    frames = np.lib.stride_tricks.sliding_window_view(pad, win)[::hop][:n] * w
    X = np.fft.rfft(frames, axis=1)
    mag = np.abs(X)
    noise = _noise_spectrum(mag)
    eps = 1e-12
    gain = np.ones(mag.shape[1])
    prev_mag = np.zeros(mag.shape[1])
    prev_noise = noise[0]
    G = np.empty_like(mag)
    for t in range(n):
        prev = prev_mag / (prev_noise + eps) * gain
        cur = np.where(mag[t] > noise[t], mag[t] / (noise[t] + eps) - 1.0, 0.0)
        snr = 0.98 * prev + 0.02 * cur
        gain = np.clip(snr / (over_subtraction + snr), min_gain, 1.0)
        G[t] = gain
        prev_mag, prev_noise = mag[t], noise[t]
    out = np.fft.irfft(X * G, n=win, axis=1) * w
    acc = np.zeros((n + 1) * hop)
    for t in range(n):
        acc[t * hop:t * hop + win] += out[t]
    return acc[hop:hop + len(y)]


# RFC 7587 s. 3.1.1: 16-20 kbit/s for wideband speech; +-4 kbit/s the margin (mine); odds mine.
OPUS_RANGES: dict[str, Any] = {"p_opus": 0.5, "opus_kbps": (12.0, 24.0)}


def draw_opus(rng: np.random.Generator, ranges: dict[str, Any] = OPUS_RANGES) -> dict[str, float]:
    """The codec field of a ``Channel`` (empty: none), two draws whatever the odds."""
    u = float(rng.random())
    kbps = float(rng.uniform(*ranges["opus_kbps"]))
    return {} if u >= ranges["p_opus"] else {"opus_kbps": kbps}


def opus_roundtrip(x: np.ndarray, sr: int, kbps: float) -> np.ndarray:
    """``x`` (mono at ``sr``) encoded as Opus at ``kbps`` kbit/s (libopus, VoIP mode) and decoded
    back to ``sr``; same length (the decoder's pre-skip is applied by the Ogg reader)."""
    import subprocess

    import imageio_ffmpeg

    y = np.asarray(x, dtype=np.float32)
    if y.size == 0:
        return y.astype(np.float64)
    exe = imageio_ffmpeg.get_ffmpeg_exe()
    raw = ["-f", "f32le", "-ar", str(int(sr)), "-ac", "1"]
    enc = subprocess.run([exe, "-hide_banner", "-loglevel", "error", *raw, "-i", "pipe:0", "-c:a", "libopus",
                          "-b:a", f"{int(round(kbps * 1000))}", "-application", "voip", "-f", "ogg", "pipe:1"],
                         input=np.clip(y, -1, 1).tobytes(), capture_output=True)
    if enc.returncode != 0:
        raise RuntimeError(f"opus encode failed: {enc.stderr.decode(errors='replace').strip()[:200]}")
    dec = subprocess.run([exe, "-hide_banner", "-loglevel", "error", "-f", "ogg", "-i", "pipe:0", *raw, "pipe:1"],
                         input=enc.stdout, capture_output=True)
    if dec.returncode != 0:
        raise RuntimeError(f"opus decode failed: {dec.stderr.decode(errors='replace').strip()[:200]}")
    out = np.frombuffer(dec.stdout, dtype=np.float32).astype(np.float64)
    return np.pad(out, (0, max(0, len(y) - len(out))))[: len(y)]


@dataclass(frozen=True)
class Capture:
    """The odds that a channelled take's capture ran each stage (0: never; the take is then as
    without it, byte for byte)."""

    p_agc: float = 0.0
    p_ns: float = 0.0
    p_opus: float = 0.0

    def tag(self) -> str:
        """What a cache key holds of it ("" when nothing is drawn, so older keys stay valid)."""
        parts = []
        if self.p_agc > 0:
            parts.append(f"agc v{AGC_VERSION} p{self.p_agc}")
        if self.p_ns > 0:
            parts.append(f"ns v{NS_VERSION} p{self.p_ns}")
        if self.p_opus > 0:
            parts.append(f"opus v{OPUS_VERSION} p{self.p_opus}")
        return " ".join(parts)

    def draw(self, agc_rng: np.random.Generator, ns_rng: np.random.Generator,
             opus_rng: np.random.Generator) -> dict[str, float]:
        """The ``Channel`` fields of one take (each stage on its own stream)."""
        out: dict[str, float] = {}
        if self.p_agc > 0:
            out.update(draw_agc(agc_rng, {**AGC_RANGES, "p_agc": self.p_agc}))
        if self.p_ns > 0:
            out.update(draw_ns(ns_rng, {**NS_RANGES, "p_ns": self.p_ns}))
        if self.p_opus > 0:
            out.update(draw_opus(opus_rng, {**OPUS_RANGES, "p_opus": self.p_opus}))
        return out


NO_CAPTURE = Capture()
