"""The channel model: what lies between a voice and a recording (room, noise, microphone,
converter, codec), drawn at random per take so the corpus sounds like the world.

The chain, in the order sound meets it: room reverberation (a synthetic exponentially decaying
noise impulse response after the direct path), background noise (stationary coloured noise or
babble-like modulated speech-shaped noise) at an SNR against the voice's active level,
microphone (high-pass, spectral tilt, one resonance), a static gain to a peak level, occasional
clipping, optionally a phone's spectral noise suppression, a noise gate (digital silence between
sounds), optionally a phone's dynamic automatic gain control (the two optional stages are
``nsa.corpus.capture``'s, drawn by its ``Capture``, not by ``draw_channel``, so the corpus's draws
are unchanged), the converter's sample rate (anti-aliased resampling), a lossy codec's low-pass
and optionally a voice-note codec (Opus; ``nsa.corpus.capture`` likewise). The result is returned at the
input rate so audio and motion keep their frame alignment. Ranges: ``CHANNEL_RANGES`` (and
docs/CORPUS.md). Every draw comes from the given generator, so a take's channel is seeded.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.signal import butter, fftconvolve, lfilter, sosfilt

from nsa.corpus.capture import AGC_RANGES, agc, noise_suppress, opus_roundtrip
from nsa.io.audio import resample

SAMPLE_RATES = (8000, 11025, 16000, 22050, 32000, 44100, 48000)
CHANNELS = ("world", "none")

# The documented ranges (docs/CORPUS.md); every draw below reads them.
CHANNEL_RANGES: dict[str, Any] = {
    "p_pristine": 0.1,             # a studio take: no channel at all
    "p_reverb": 0.8, "rt60_s": (0.1, 0.8), "drr_db": (-3.0, 12.0),
    "p_babble": 0.4, "snr_db": (5.0, 35.0), "noise_tilt_db_oct": (-6.0, 0.0),
    "highpass_hz": (50.0, 300.0), "tilt_db_oct": (-3.0, 3.0),
    "eq_hz": (300.0, 5000.0), "eq_gain_db": (-8.0, 8.0), "eq_q": (0.7, 2.5),
    "peak_dbfs": (-30.0, -1.0), "p_clip": 0.05, "clip_over_db": (1.0, 6.0),
    "p_gate": 0.3, "gate_above_noise_db": (3.0, 10.0),
    "p_codec": 0.5, "codec_lowpass_hz": (3400.0, 16000.0),
}


@dataclass(frozen=True)
class Channel:
    """One draw of the chain (``None`` fields: that stage is absent)."""

    rt60_s: float | None = None
    drr_db: float | None = None
    noise: str | None = None       # "stationary" | "babble"
    snr_db: float | None = None
    noise_tilt_db_oct: float = 0.0
    highpass_hz: float | None = None
    tilt_db_oct: float = 0.0
    eq_hz: float | None = None
    eq_gain_db: float = 0.0
    eq_q: float = 1.0
    peak_dbfs: float | None = None
    clip_over_db: float | None = None
    gate_above_noise_db: float | None = None
    ns_over_subtraction: float | None = None  # phone noise suppression (nsa.corpus.capture; not drawn here)
    ns_min_gain: float | None = None
    agc_target_dbfs: float | None = None  # automatic gain control (likewise)
    agc_gain_db: float | None = None
    agc_release_s: float | None = None
    opus_kbps: float | None = None  # a voice-note codec after everything (likewise)
    sample_rate: int | None = None
    codec_lowpass_hz: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if v is not None}


def draw_channel(rng: np.random.Generator, ranges: dict[str, Any] = CHANNEL_RANGES) -> Channel:
    """A random chain; a fraction ``p_pristine`` of takes get none."""
    r = ranges
    u = lambda key: float(rng.uniform(*r[key]))  # noqa: E731
    if rng.random() < r["p_pristine"]:
        return Channel()
    reverb = rng.random() < r["p_reverb"]
    sr = int(rng.choice(SAMPLE_RATES))
    codec_hz = u("codec_lowpass_hz") if rng.random() < r["p_codec"] else None
    if codec_hz is not None and codec_hz >= 0.45 * sr:
        codec_hz = None  # the converter's own anti-aliasing already cuts lower
    return Channel(
        rt60_s=u("rt60_s") if reverb else None, drr_db=u("drr_db") if reverb else None,
        noise="babble" if rng.random() < r["p_babble"] else "stationary", snr_db=u("snr_db"),
        noise_tilt_db_oct=u("noise_tilt_db_oct"),
        highpass_hz=u("highpass_hz"), tilt_db_oct=u("tilt_db_oct"),
        eq_hz=u("eq_hz"), eq_gain_db=u("eq_gain_db"), eq_q=u("eq_q"),
        peak_dbfs=u("peak_dbfs"),
        clip_over_db=u("clip_over_db") if rng.random() < r["p_clip"] else None,
        gate_above_noise_db=u("gate_above_noise_db") if rng.random() < r["p_gate"] else None,
        sample_rate=sr, codec_lowpass_hz=codec_hz)


# --- stages --------------------------------------------------------------------------------------
def room_ir(rt60_s: float, drr_db: float, sr: int, rng: np.random.Generator) -> np.ndarray:
    """Direct path then exponentially decaying noise (60 dB down at ``rt60_s``), the reverberant
    tail's energy ``drr_db`` below the direct path's; high frequencies decay faster (air and
    wall absorption) by a gentle low-pass on the tail."""
    n = max(2, int(rt60_s * sr))
    t = np.arange(n) / sr
    tail = rng.standard_normal(n) * np.exp(-6.908 * t / rt60_s)
    tail[: int(0.002 * sr)] = 0.0  # the first reflection arrives a few ms after the direct sound
    tail = sosfilt(butter(1, min(6000.0, 0.45 * sr), fs=sr, output="sos"), tail)
    tail *= np.sqrt(10 ** (-drr_db / 10) / max(np.sum(tail ** 2), 1e-20))
    tail[0] = 1.0
    return tail


def reverberate(x: np.ndarray, rt60_s: float, drr_db: float, sr: int, rng: np.random.Generator) -> np.ndarray:
    """``x`` in a room; same length, onsets unmoved (the direct path is at lag 0)."""
    return fftconvolve(x, room_ir(rt60_s, drr_db, sr, rng))[: len(x)]


def _tilted(noise: np.ndarray, db_per_octave: float, sr: int) -> np.ndarray:
    """Noise with a spectral slope of ``db_per_octave`` (0 white, -3 pink, -6 brown), shaped in
    the frequency domain relative to 1 kHz."""
    spec = np.fft.rfft(noise)
    f = np.maximum(np.fft.rfftfreq(len(noise), 1.0 / sr), 20.0)
    spec *= (f / 1000.0) ** (db_per_octave / (20 * np.log10(2)))
    return np.fft.irfft(spec, n=len(noise))


def babble(n: int, sr: int, rng: np.random.Generator, talkers: int | None = None) -> np.ndarray:
    """Babble-like noise: several talkers of speech-shaped noise (-6 dB/octave above 500 Hz,
    formant-like band emphasis), each amplitude-modulated at a syllable rate of 3–6 Hz."""
    k = int(talkers or rng.integers(3, 8))
    t = np.arange(n) / sr
    out = np.zeros(n)
    for _ in range(k):
        v = _tilted(rng.standard_normal(n), -6.0, sr)
        v = sosfilt(butter(2, [200.0, min(4000.0, 0.45 * sr)], "bandpass", fs=sr, output="sos"), v)
        rate = rng.uniform(3.0, 6.0)
        env = np.clip(np.sin(2 * np.pi * rate * t + rng.uniform(0, 2 * np.pi)) + 0.3, 0.0, None) ** 1.5
        out += v / (np.std(v) + 1e-12) * env
    return out


def active_level(x: np.ndarray, sr: int) -> float:
    """RMS over the 10 ms blocks within 30 dB of the loudest one (the voice's active level, as
    speech-level meters measure it, so leading silence does not lower it)."""
    b = max(1, int(0.01 * sr))
    m = len(x) // b
    if m == 0:
        return float(np.sqrt(np.mean(x ** 2)) if x.size else 0.0)
    p = np.mean(x[: m * b].reshape(m, b) ** 2, axis=1)
    return float(np.sqrt(np.mean(p[p >= p.max() * 1e-3])))


def add_noise(x: np.ndarray, kind: str, snr_db: float, tilt_db_oct: float, sr: int,
              rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """``x`` plus noise ``snr_db`` below its active level, and the noise's RMS."""
    if kind == "babble":
        noise = babble(len(x), sr, rng)
    else:
        noise = _tilted(rng.standard_normal(len(x)), tilt_db_oct, sr)
    rms = active_level(x, sr) * 10 ** (-snr_db / 20)
    if rms == 0:
        return x, 0.0
    return x + noise * (rms / (np.sqrt(np.mean(noise ** 2)) + 1e-20)), rms


def _peaking(f0: float, gain_db: float, q: float, sr: int) -> tuple[np.ndarray, np.ndarray]:
    """RBJ peaking-EQ biquad."""
    a = 10 ** (gain_db / 40)
    w = 2 * np.pi * f0 / sr
    al = np.sin(w) / (2 * q)
    b = np.array([1 + al * a, -2 * np.cos(w), 1 - al * a])
    den = np.array([1 + al / a, -2 * np.cos(w), 1 - al / a])
    return b / den[0], den / den[0]


def microphone(x: np.ndarray, ch: Channel, sr: int) -> np.ndarray:
    y = x
    if ch.highpass_hz:
        y = sosfilt(butter(2, ch.highpass_hz, "highpass", fs=sr, output="sos"), y)
    if ch.tilt_db_oct:
        y = _tilted(y, ch.tilt_db_oct, sr)
    if ch.eq_hz and ch.eq_hz < 0.45 * sr:
        y = lfilter(*_peaking(ch.eq_hz, ch.eq_gain_db, ch.eq_q, sr), y)
    return y


def noise_gate(x: np.ndarray, threshold_rms: float, sr: int) -> np.ndarray:
    """Zero the 10 ms blocks quieter than ``threshold_rms`` (a phone's noise suppression: digital
    silence between sounds), with 5 ms ramps so the gate does not click."""
    b = max(1, int(0.01 * sr))
    m = -(-len(x) // b)
    pad = np.zeros(m * b)
    pad[: len(x)] = x
    p = np.mean(pad.reshape(m, b) ** 2, axis=1)
    keep = (p >= threshold_rms ** 2).astype(float)
    g = np.repeat(keep, b)[: len(x)]
    ramp = max(1, int(0.005 * sr))
    g = np.convolve(g, np.ones(ramp) / ramp, mode="same")
    return x * g


def apply_channel(x: np.ndarray, sr: int, ch: Channel, rng: np.random.Generator) -> np.ndarray:
    """``x`` (mono at ``sr``) through the chain ``ch``; float32 at ``sr``, same length."""
    y = np.asarray(x, dtype=np.float64)
    if ch == Channel():
        return y.astype(np.float32)
    if ch.rt60_s:
        y = reverberate(y, ch.rt60_s, ch.drr_db or 0.0, sr, rng)
    noise_rms = 0.0
    if ch.noise and ch.snr_db is not None:
        y, noise_rms = add_noise(y, ch.noise, ch.snr_db, ch.noise_tilt_db_oct, sr, rng)
    y = microphone(y, ch, sr)
    gain = 1.0
    if ch.peak_dbfs is not None:
        over = ch.clip_over_db or 0.0
        gain = 10 ** ((ch.peak_dbfs if not over else over) / 20) / (float(np.abs(y).max()) or 1.0)
        y = y * gain
    if ch.clip_over_db:
        y = np.clip(y, -1.0, 1.0)
    if ch.ns_over_subtraction is not None:  # the capture's processing, in WebRTC's order: NS, then AGC
        y = noise_suppress(y, sr, ch.ns_over_subtraction, ch.ns_min_gain or 1.0)
    if ch.gate_above_noise_db and noise_rms > 0:
        y = noise_gate(y, noise_rms * gain * 10 ** (ch.gate_above_noise_db / 20), sr)
    if ch.agc_target_dbfs is not None:
        y = agc(y, sr, ch.agc_target_dbfs, ch.agc_gain_db or 0.0, ch.agc_release_s or AGC_RANGES["agc_release_s"][0])
    if ch.sample_rate and ch.sample_rate != sr:
        y = resample(resample(y, sr, ch.sample_rate), ch.sample_rate, sr).astype(np.float64)
        y = np.pad(y, (0, max(0, len(x) - len(y))))[: len(x)]
    if ch.codec_lowpass_hz:
        y = sosfilt(butter(8, ch.codec_lowpass_hz, fs=sr, output="sos"), y)
    if ch.opus_kbps is not None:
        y = opus_roundtrip(y, sr, ch.opus_kbps)
    return np.clip(y, -1.0, 1.0).astype(np.float32)


# --- the copies a user's clip arrives as (the channel-invariance check) --------------------------
RECORDINGS = ("wav_48k", "wav_16k", "wav_8k", "ogg_vorbis", "mp3_128k", "noise_20db", "reverb_0.5s")


def _ffmpeg(src: Path, dst: Path, *args: str) -> None:
    import subprocess

    import imageio_ffmpeg

    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-y",
           "-i", str(src), *args, str(dst)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"ffmpeg failed on {src}: {done.stderr.strip()[:200]}")


# The user's conditions, deliberately not the corpus channel model's generators (a check made
# with the noise and room we train on would measure our own training conditions): pink noise
# from an IIR filter (J. O. Smith's 3-pole approximation of 1/f) on Philox draws, and a
# shoebox room simulated by pyroomacoustics' image-source method, not the exponential-noise
# tail of ``room_ir``.
USER_ROOM: dict[str, Any] = {"size_m": (6.0, 4.5, 2.8), "source_m": (2.0, 1.6, 1.5), "mic_m": (2.5, 1.9, 1.4),
             "absorption": 0.28, "max_order": 60}  # measured RT60 0.48 s, DRR +4 dB at 0.59 m
_PINK_B = np.array([0.049922035, -0.095993537, 0.050612699, -0.004408786])
_PINK_A = np.array([1.0, -2.494956002, 2.017265875, -0.522189400])


def _user_rng(seed: int) -> np.random.Generator:
    return np.random.Generator(np.random.Philox(np.random.SeedSequence([seed, 0x05E2])))


def user_noise(x: np.ndarray, snr_db: float, sr: int, rng: np.random.Generator) -> np.ndarray:
    """``x`` plus pink noise ``snr_db`` below its active level (``active_level``)."""
    noise = lfilter(_PINK_B, _PINK_A, rng.standard_normal(len(x) + sr))[sr:]  # filter settled
    rms = active_level(x, sr) * 10 ** (-snr_db / 20)
    return x + noise * (rms / (np.sqrt(np.mean(noise ** 2)) + 1e-20))


def user_room_ir(sr: int, room_spec: Mapping[str, Any] = USER_ROOM) -> np.ndarray:
    """The impulse response of ``room_spec`` (``USER_ROOM``'s keys; pyroomacoustics, image
    sources), direct path at lag 0."""
    try:
        import pyroomacoustics as pra
    except ImportError as e:  # only the channel-invariance check needs it (the 'test' extra)
        raise RuntimeError("the user's room needs pyroomacoustics (pip install 'nsa[test]')") from e
    r = room_spec
    room = pra.ShoeBox(list(r["size_m"]), fs=sr, materials=pra.Material(r["absorption"]),
                       max_order=r["max_order"], use_rand_ism=False)
    room.add_source(list(r["source_m"]))
    room.add_microphone(list(r["mic_m"]))
    room.compute_rir()
    h = np.asarray(room.rir[0][0], dtype=np.float64)
    d = int(np.argmax(np.abs(h)))
    return h[d:] / h[d]


def recordings(x: np.ndarray, sr: int, folder: str | Path, seed: int = 0) -> dict[str, Path]:
    """Write ``x`` (mono at ``sr``) as the files a user's clip arrives as: WAV at 48, 16 and
    8 kHz (16-bit), OGG Vorbis and MP3 at 128 kbit/s (ffmpeg's libvorbis and libmp3lame, default
    settings otherwise), with pink noise 20 dB below the active level (``user_noise``), and in a
    room of RT60 ~0.5 s (``user_room_ir``). Returns name -> path (read them back with
    ``nsa.io.audio``)."""
    import soundfile as sf

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = _user_rng(seed)
    x = np.asarray(x, dtype=np.float64)
    out: dict[str, Path] = {}
    for rate in (48000, 16000, 8000):
        p = folder / f"wav_{rate // 1000}k.wav"
        sf.write(p, resample(x, sr, rate), rate, subtype="PCM_16")
        out[p.stem] = p
    src = out["wav_48k"]
    out["ogg_vorbis"] = folder / "ogg_vorbis.ogg"
    _ffmpeg(src, out["ogg_vorbis"], "-c:a", "libvorbis")
    out["mp3_128k"] = folder / "mp3_128k.mp3"
    _ffmpeg(src, out["mp3_128k"], "-c:a", "libmp3lame", "-b:a", "128k")
    out["noise_20db"] = folder / "noise_20db.wav"
    sf.write(out["noise_20db"], np.clip(user_noise(x, 20.0, sr, rng), -1, 1), sr, subtype="PCM_16")
    out["reverb_0.5s"] = folder / "reverb_0.5s.wav"
    wet = fftconvolve(x, user_room_ir(sr))[: len(x)]
    sf.write(out["reverb_0.5s"], np.clip(wet, -1, 1), sr, subtype="PCM_16")
    return out
