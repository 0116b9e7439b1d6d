"""Audio in and out: any soundfile format, mixed to mono, resampled to the model's rate."""

from __future__ import annotations

import logging
import os
import struct
from dataclasses import dataclass
from math import gcd
from pathlib import Path

import numpy as np
import soundfile as sf

from nsa.errors import InputError
from nsa.io.atomic import atomic_path

log = logging.getLogger(__name__)

# A sample this close to full scale is counted as clipped (16-bit full scale is 32767/32768).
CLIP_LEVEL = 0.999
CLIP_WARN_FRACTION = 1e-4
# Bounds of a believable file: anything outside is a damaged header, refused before resampling
# (a 1 Hz header would ask resample_poly for 48000 output samples per input sample).
MIN_RATE, MAX_RATE = 1000, 768_000
MAX_CHANNELS = 64
BLOCK_FRAMES = 1 << 16
# What a phone, a messenger or a browser records and libsndfile does not read: AAC in MP4/M4A/3GP
# (iPhone and most Android recorders), raw AAC, AMR, WebM. Decoded by the ffmpeg binary that
# imageio-ffmpeg ships (a dependency of nsa), and only these: ffmpeg decodes a damaged WAV or FLAC
# without a word, where libsndfile's refusal is what a user needs.
FFMPEG_SUFFIXES = (".m4a", ".mp4", ".aac", ".3gp", ".amr", ".webm")
# Every file suffix load_audio reads (libsndfile >= 1.1 decodes MP3 and Opus in OGG); the commands
# that take a folder of clips pick these up. AIFF (a Mac's recorder, GarageBand, Logic) and .opus
# (Ogg Opus under its own suffix: a messenger's voice note) are libsndfile's too: without them here
# a folder's .aiff and .opus clips were left out without a word.
READ_SUFFIXES = (".wav", ".flac", ".ogg", ".opus", ".mp3", ".aiff", ".aif") + FFMPEG_SUFFIXES


@dataclass(frozen=True)
class Audio:
    """Mono float32 samples at ``sr``; ``source_sr``/``source_channels`` describe the file."""

    samples: np.ndarray
    sr: int
    clipped_fraction: float = 0.0
    source_sr: int = 0
    source_channels: int = 1
    path: Path | None = None

    @property
    def duration(self) -> float:
        return len(self.samples) / self.sr


def to_mono(x: np.ndarray) -> np.ndarray:
    """Mix ``(n,)`` or ``(n, channels)`` down to ``(n,)`` by averaging the channels."""
    x = np.asarray(x)
    return x if x.ndim == 1 else x.mean(axis=1)


# Resampled about this many output samples at a time (5.5 s at 48 kHz): one resample_poly call
# over a whole clip held it in float64 at both rates (0.7 MB per second of 16 kHz audio made
# 48 kHz: 430 MB for ten minutes) where the result is 0.19 MB per second.
RESAMPLE_BLOCK = 1 << 18


def resample(x: np.ndarray, sr_from: int, sr_to: int, *, block: int = RESAMPLE_BLOCK) -> np.ndarray:
    """Polyphase resampling (scipy.signal.resample_poly) between integer rates, as float32.

    A long clip goes through resample_poly in overlapping pieces (``block`` output samples each)
    whose inputs start on a multiple of the down factor, so each output sample is summed from the
    same input samples and filter taps in the same order as in one call, bit for bit; the overlap
    (the filter's half length) is cut off each piece."""
    if sr_from == sr_to:
        return np.asarray(x, dtype=np.float32)
    # scipy.signal costs ~0.5 s to import: only a clip at another rate pays for it.
    from scipy.signal import resample_poly

    g = gcd(int(sr_from), int(sr_to))
    up, down = sr_to // g, sr_from // g
    x = np.asarray(x)
    step = down * max(1, block // up)  # input samples per piece: a whole number of down factors
    # resample_poly's filter reaches 10 * max(up, down) samples each way at the up rate
    reach = down * ((10 * max(up, down) // up + 2) // down + 1)
    if x.size <= step + reach:
        return resample_poly(np.asarray(x, dtype=np.float64), up, down).astype(np.float32)
    n_out = -(-x.size * up // down)
    out = np.empty(n_out, dtype=np.float32)
    for s in range(0, x.size, step):
        a, e = max(0, s - reach), min(x.size, s + step)
        y = resample_poly(np.asarray(x[a:min(x.size, e + reach)], dtype=np.float64), up, down)
        m0, m1, at = s * up // down, (n_out if e == x.size else e * up // down), a * up // down
        out[m0:m1] = y[m0 - at:m1 - at]
    return out


def clipped_fraction(x: np.ndarray, level: float = CLIP_LEVEL) -> float:
    """Fraction of samples at or beyond ``level`` of full scale (computed before any resampling)."""
    x = np.asarray(x)
    return float(np.mean(np.abs(x) >= level)) if x.size else 0.0


def _check_wav_length(path: Path) -> None:
    """Reject a RIFF/WAVE file whose data chunk claims more bytes than the file holds.

    libsndfile silently reads what is there, so a copy cut short would otherwise load as a
    shorter clip and shift every audio/motion length check by an unknown amount.
    """
    size = path.stat().st_size
    with path.open("rb") as f:
        head = f.read(12)
        if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
            return
        pos = 12
        while pos + 8 <= size:
            f.seek(pos)
            cid, clen = struct.unpack("<4sI", f.read(8))
            if cid == b"data":
                if pos + 8 + clen > size:
                    raise InputError(f"truncated WAV: data chunk declares {clen} bytes but only "
                                     f"{size - pos - 8} are present", path=path)
                return
            pos += 8 + clen + (clen & 1)
        raise InputError("WAV file has no data chunk", path=path)


def _read_decoded(path: Path) -> tuple[np.ndarray, int]:
    """``_read`` of an ``FFMPEG_SUFFIXES`` file: its first audio stream decoded by ffmpeg to a
    temporary float WAV (rate and channels kept), then read as any WAV."""
    import subprocess
    import tempfile

    import imageio_ffmpeg

    with tempfile.TemporaryDirectory(prefix="nsa-audio-") as tmp:
        wav = Path(tmp) / "decoded.wav"
        cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-nostdin", "-hide_banner", "-loglevel", "error",
               "-i", f"file:{path}", "-map", "0:a:0", "-vn", "-c:a", "pcm_f32le", wav]  # file: a name with ':' is no protocol
        try:
            done = subprocess.run(cmd, capture_output=True, timeout=600)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise InputError(f"cannot decode {path.suffix} audio with ffmpeg ({e})", path=path) from e
        # At -loglevel error ffmpeg says nothing about a whole file; a cut one still exits 0 with the
        # audio up to the cut ("partial file"): refused, as a truncated WAV is, not read shorter.
        said = done.stderr.decode(errors="replace").strip().splitlines()
        if done.returncode != 0 or said or not wav.is_file():
            why = said[0].split("] ")[-1] if said else "no audio written"
            why = "no audio stream in it" if "matches no streams" in why else why  # -map 0:a:0 found none
            raise InputError(f"cannot decode {path.suffix} audio (ffmpeg: {why}): a damaged or "
                             "truncated file, or one with no sound?", path=path)
        try:
            return _read(wav)
        except InputError as e:
            raise InputError(f"decoded by ffmpeg, then: {e}".replace(str(wav), "the decoded WAV"),
                             path=path) from e


def _read(path: Path) -> tuple[np.ndarray, int]:
    """All frames as float32 ``(n, channels)``, read block by block.

    The header's frame count is not trusted for allocation (a damaged FLAC header declared 1.7e9
    frames: reading it in one piece asked for 6.5 GiB); fewer frames than it declares is a
    truncated file.
    """
    try:
        # bytes, as the OS gave the name: soundfile encodes a str strictly, so a name that is not
        # UTF-8 (a Latin-1 name from an old share or SD card) could not be opened
        with sf.SoundFile(os.fsencode(path)) as f:
            declared, file_sr, channels = f.frames, f.samplerate, f.channels
            if not MIN_RATE <= file_sr <= MAX_RATE:
                raise InputError(f"sample rate {file_sr} Hz is outside {MIN_RATE}..{MAX_RATE} Hz "
                                 "(a damaged header?)", path=path, field="sample rate")
            if not 1 <= channels <= MAX_CHANNELS:
                raise InputError(f"{channels} channels; expected 1..{MAX_CHANNELS}", path=path,
                                 field="channels")
            blocks, done = [], 0
            while True:
                block = f.read(BLOCK_FRAMES, dtype="float32", always_2d=True)
                if not len(block):
                    break
                finite = np.isfinite(block)
                if not finite.all():
                    # a float file written from broken data: the front end's features come out NaN
                    # ("audio features contain NaN", no file named), and replay rested without a word
                    at = done + int(np.argmin(finite.all(axis=1)))
                    raise InputError(f"NaN or infinite values (the first at {at / file_sr:.3f} s); "
                                     "expected finite audio", path=path, field="samples")
                blocks.append(block)
                done += len(block)
    except (sf.LibsndfileError, RuntimeError, TypeError, ValueError, OverflowError) as e:
        if isinstance(e, InputError):
            raise
        # a format neither libsndfile nor FFMPEG_SUFFIXES covers: say what reads and how to convert it
        # (libsndfile's "Error opening b'/the/path': " repeats the path the line starts with)
        why = str(e).split("': ", 1)[-1] if str(e).startswith("Error opening") else str(e)
        target = f"{path.stem}-converted.wav" if path.suffix.lower() == ".wav" else f"{path.stem}.wav"
        raise InputError(f"cannot read audio ({why}); expected WAV, FLAC, OGG (Vorbis or Opus), MP3, AIFF or "
                         f"{'/'.join(x[1:].upper() for x in FFMPEG_SUFFIXES)}: convert it first, e.g. "
                         f"ffmpeg -i '{path.name}' '{target}'", path=path) from e
    data = np.concatenate(blocks) if blocks else np.zeros((0, channels), np.float32)
    if 0 < len(data) < declared:
        raise InputError(f"truncated or damaged audio: the header declares {declared} frames but "
                         f"only {len(data)} could be decoded", path=path, field="frames")
    return data, int(file_sr)


#: The front end's band reaches 3800 Hz (nsa.features): an analog channel sampled below this loses it.
MIN_ANALOG_AUDIO_RATE = 8000
#: A C3D voice peaking below -60 dBFS of its board (10 dB above the front end's -70 dBFS minimum
#: floor) is warned about: its BITS or SCALE probably do not describe the board.
QUIET_ANALOG_PEAK = 10 ** (-60 / 20)


def c3d_channel(path: str | Path) -> tuple[Path, str] | None:
    """``take.c3d:Mic`` as (``take.c3d``, ``"Mic"``): a clip that is a C3D's analog channel (only
    when no file has that whole name); None for anything else."""
    text = str(path)
    i = text.lower().rfind(".c3d:")
    if i < 0 or Path(text).exists():
        return None
    channel = text[i + 5:]
    return None if not channel.strip() or "/" in channel or os.sep in channel else (Path(text[: i + 4]), channel)


def load_c3d_audio(path: str | Path, channel: str, sr: int | None = 48000, field: str = "audio", *,
                   warn_clipping: bool = True) -> Audio:
    """The analog channel ``channel`` of a C3D as audio at ``sr`` (``None``: its ANALOG:RATE), relative
    to the converter's full scale as a WAV's samples are: ``(raw - OFFSET) / 2**(BITS - 1)``
    (``nsa.io.mocap.read_c3d_analog``'s value over its ``full_scale``), so a voice at -30 dBFS of the
    board is at -30 dBFS here, and the front end's minimum floor (``min_floor_dbfs``) and the clipping
    count mean what they mean for a WAV. Clipping: samples at or beyond CLIP_LEVEL of full scale,
    counted on the channel's own samples. A float C3D without ANALOG:BITS has no known full scale:
    its values in the channel's units, clipping not measured."""
    from nsa.io.mocap import read_c3d_analog

    path = Path(path)
    ch = read_c3d_analog(path, channel)
    rate = int(round(ch.rate))
    if abs(ch.rate - rate) > 1e-6 * ch.rate:
        raise InputError(f"analog channel {ch.name!r} is sampled at {ch.rate:g} Hz, not a whole number of "
                         "hertz", path=path, field=field)
    if rate < MIN_ANALOG_AUDIO_RATE:
        raise InputError(f"analog channel {ch.name!r} is sampled at {rate} Hz; audio needs at least "
                         f"{MIN_ANALOG_AUDIO_RATE} Hz (the front end's band reaches 3.8 kHz)", path=path,
                         field=field)
    if not np.isfinite(ch.samples).all():
        raise InputError(f"analog channel {ch.name!r} holds non-finite samples", path=path, field=field)
    if ch.full_scale > 0:
        samples, clip = ch.samples / ch.full_scale, clipped_fraction(ch.samples / ch.full_scale)
        peak = float(np.max(np.abs(samples))) if samples.size else 0.0
        if peak < QUIET_ANALOG_PEAK:
            # A voice this far down is near silence to the front end's -70 dBFS floor: more often a
            # BITS or SCALE that does not describe the board (volts stored with SCALE 1) than a voice.
            (log.warning if warn_clipping else log.debug)(
                "%s:%s peaks at %s of the board's full scale (ANALOG:BITS %d, SCALE x GEN_SCALE %g %s per "
                "count): near silence to the front end; check the board's BITS and SCALE", path, ch.name,
                f"{20 * np.log10(peak):.1f} dBFS" if peak > 0 else "zero", ch.bits,
                ch.full_scale / 2 ** (ch.bits - 1), ch.units or "units")
    else:
        samples, clip = ch.samples, 0.0
    _log_clipping(f"{path}:{ch.name}", clip, warn_clipping)
    out_sr = rate if sr is None else int(sr)
    return Audio(samples=resample(samples, rate, out_sr), sr=out_sr, clipped_fraction=clip, source_sr=rate,
                 path=path)


def _log_clipping(what: str, clip: float, warn: bool) -> None:
    # A handful of full-scale samples is normal in a loud recording; warn when clipping is
    # frequent enough to distort the spectrum (and so the MFCCs).
    if clip >= CLIP_WARN_FRACTION and warn:
        log.warning("%s: %.3g%% of samples are clipped (at full scale); features may be distorted",
                    what, 100 * clip)
    elif clip > 0:
        log.debug("%s: %.3g%% of samples at full scale", what, 100 * clip)


def load_audio(path: str | Path, sr: int | None = 48000, *, warn_clipping: bool = True,
               min_duration_s: float = 0.0) -> Audio:
    """Read WAV/FLAC/OGG/MP3 (libsndfile >= 1.1), or a phone's AAC/AMR/WebM (``FFMPEG_SUFFIXES``,
    decoded by ffmpeg), as mono float32, resampled to ``sr`` (``None`` keeps the file's rate),
    or ``take.c3d:CHANNEL``: that analog channel of a C3D (:func:`load_c3d_audio`).

    Clipping is measured on the file's own samples, returned in ``clipped_fraction`` and logged as
    a warning (``warn_clipping=False``: at debug level, for a caller that reports many files at once).
    ``min_duration_s``: a shorter clip is refused naming the file (a synthesis's one motion frame:
    a clip shorter than that gives no frame, and nothing downstream has one to work on).
    """
    analog = c3d_channel(path)
    if analog is not None:
        return load_c3d_audio(*analog, sr, warn_clipping=warn_clipping)
    path = Path(path)
    if not path.is_file():
        raise InputError("is a folder; expected an audio file" if path.is_dir() else "audio file not found",
                         path=path)
    if path.suffix.lower() in (".wav", ".wave"):
        _check_wav_length(path)
    data, file_sr = _read_decoded(path) if path.suffix.lower() in FFMPEG_SUFFIXES else _read(path)
    if data.shape[0] == 0:
        raise InputError("audio file holds no samples", path=path)
    if data.shape[0] < min_duration_s * file_sr:
        raise InputError(f"{1000 * data.shape[0] / file_sr:.1f} ms of audio: shorter than one motion frame "
                         f"({1000 * min_duration_s:.1f} ms); nothing to animate", path=path)
    channels = data.shape[1]
    clip = max(clipped_fraction(data[:, c]) for c in range(channels))
    mono = to_mono(data).astype(np.float32, copy=False)
    del data  # a long clip's file-rate channels are not kept while it is resampled
    _log_clipping(str(path), clip, warn_clipping)
    out_sr = int(file_sr) if sr is None else int(sr)
    samples = resample(mono, int(file_sr), out_sr)
    return Audio(samples=samples, sr=out_sr, clipped_fraction=clip, source_sr=int(file_sr),
                 source_channels=channels, path=path)


def save_audio(path: str | Path, samples: np.ndarray, sr: int, subtype: str = "PCM_16") -> Path:
    """Write mono samples atomically; the format follows the extension (.wav, .flac, .ogg)."""
    path = Path(path)
    x = np.asarray(samples, dtype=np.float32)
    if x.ndim != 1:
        raise InputError(f"expected mono samples (n,), got shape {x.shape}", path=path)
    with atomic_path(path) as tmp:
        sf.write(os.fsencode(tmp), x, int(sr), subtype=subtype if path.suffix.lower() != ".ogg" else None)
    return path
