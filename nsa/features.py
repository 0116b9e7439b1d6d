"""MFCC audio features, exactly one vector per motion frame, batch and streaming.

Frame ``t`` of a clip is the analysis window centred on the audio of motion frame ``t``: the hop
is ``sr / fps`` samples (800 at 48 kHz and 60 fps) and the window defaults to one hop (the
paper's 800-sample window). A longer window (``win_s``) is centred on the same hop block, with
zeros beyond the ends of the clip. The filterbank, power spectrum, lifter and energy follow
python_speech_features (``get_filterbanks``, ``sigproc.powspec``, ``lifter``); the framing is ours
so that fractional hops (44.1 kHz / 60 fps) and streaming give the same frames.

``D`` = ``numcep`` (13 by default): column 0 is the log frame energy (python_speech_features'
``appendEnergy``), columns 1..12 are cepstra c1..c12. Deltas are not included; add them on top.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from python_speech_features.base import get_filterbanks, lifter
from python_speech_features.sigproc import powspec
from scipy.fft import dct

from nsa.errors import InputError


@dataclass(frozen=True)
class MfccConfig:
    """The ``[features]`` section of config/model.toml."""

    numcep: int = 13
    nfilt: int = 26
    win_s: float | None = None  # None: one hop (1 / fps)
    nfft: int | None = None  # None: the next power of two >= the window
    lowfreq: float = 0.0
    highfreq: float | None = None
    preemph: float = 0.97
    ceplifter: int = 22
    window: str = "hamming"  # "hamming" or "rect"
    # Floor on frame and band energies before the log: -100 dB keeps digital silence from
    # producing cepstra tens of units away from every recorded frame.
    floor: float = 1e-10

    @classmethod
    def resolve(cls, config: MfccConfig | Mapping[str, Any] | None = None, **overrides: Any) -> MfccConfig:
        """``config`` (a config, a ``[features]`` table or None for defaults) with ``overrides``."""
        if isinstance(config, MfccConfig):
            return cls.from_mapping(asdict(config), **overrides) if overrides else config
        return cls.from_mapping(config, **overrides)

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any] | None = None, **overrides: Any) -> MfccConfig:
        merged = {**dict(cfg or {}), **overrides}
        known = set(asdict(cls()))
        unknown = sorted(set(merged) - known)
        if unknown:
            raise InputError(f"unknown MFCC option(s) {unknown}; expected some of {sorted(known)}",
                             field="features")
        return cls(**merged)


def _layout(sr: int, fps: float, cfg: MfccConfig) -> tuple[int, int, int]:
    """(window length, left padding, nfft) in samples."""
    if sr <= 0 or fps <= 0:
        raise InputError(f"sample rate and frame rate must be positive, got sr={sr}, fps={fps}")
    hop = int(round(sr / fps))
    win = hop if cfg.win_s is None else int(round(cfg.win_s * sr))
    if win < hop:
        raise InputError(f"window {win} samples is shorter than the hop {hop}", field="features.win_s")
    nfft = cfg.nfft or 1 << (win - 1).bit_length()
    if nfft < win:
        raise InputError(f"nfft {nfft} is shorter than the window {win} samples", field="features.nfft")
    return win, (win - hop) // 2, nfft


def frame_start(t: np.ndarray | int, sr: int, fps: float) -> np.ndarray:
    """First sample of motion frame ``t``'s hop block (exact for integer rates)."""
    t = np.asarray(t, dtype=np.int64)
    if float(fps).is_integer():
        return (t * int(sr)) // int(fps)
    return np.floor(t * (sr / fps) + 1e-9).astype(np.int64)


def frame_count(n_samples: int, sr: int, fps: float = 60) -> int:
    """Motion frames covered by ``n_samples`` of audio: the number of complete hop blocks."""
    if float(fps).is_integer():
        return int(n_samples) * int(fps) // int(sr)
    return int(math.floor(n_samples * fps / sr + 1e-9))


def samples_for_frames(n_frames: int, sr: int, fps: float = 60) -> int:
    """Audio samples spanned by ``n_frames`` motion frames (inverse of :func:`frame_count`)."""
    return int(frame_start(n_frames, sr, fps))


def _preemphasis(x: np.ndarray, coeff: float, prev: float) -> np.ndarray:
    y = np.empty_like(x)
    if x.size:
        y[0] = x[0] - coeff * prev
        y[1:] = x[1:] - coeff * x[:-1]
    return y


class _Kernel:
    """Frames -> MFCC rows; shared by the batch and streaming paths so they cannot drift apart."""

    def __init__(self, sr: int, fps: float, cfg: MfccConfig):
        self.sr, self.fps, self.cfg = int(sr), float(fps), cfg
        self.win, self.pad, self.nfft = _layout(self.sr, self.fps, cfg)
        if cfg.window not in ("hamming", "rect"):
            raise InputError(f"unknown window {cfg.window!r}; expected 'hamming' or 'rect'",
                             field="features.window")
        self.window = np.hamming(self.win) if cfg.window == "hamming" else np.ones(self.win)
        if cfg.numcep > cfg.nfilt:
            raise InputError(f"numcep {cfg.numcep} exceeds nfilt {cfg.nfilt}", field="features.numcep")
        self.fb = get_filterbanks(cfg.nfilt, self.nfft, self.sr, cfg.lowfreq, cfg.highfreq)

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        c = self.cfg
        if frames.shape[0] == 0:
            return np.zeros((0, c.numcep))
        pspec = powspec(frames * self.window, self.nfft)
        energy = np.maximum(pspec.sum(axis=1), c.floor)
        bands = np.maximum(pspec @ self.fb.T, c.floor)
        feat = dct(np.log(bands), type=2, axis=1, norm="ortho")[:, : c.numcep]
        feat = lifter(feat, c.ceplifter)
        feat[:, 0] = np.log(energy)
        return feat


def mfcc(samples: np.ndarray, sr: int, fps: float = 60, n_frames: int | None = None,
         config: MfccConfig | Mapping[str, Any] | None = None, **cfg: Any) -> np.ndarray:
    """MFCCs of a mono clip, one row per motion frame: ``(n_frames, numcep)`` float64.

    ``n_frames`` defaults to :func:`frame_count`; more frames than the clip covers are computed
    on zero padding, so audio and motion of a take can be given the same length.
    """
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim != 1:
        raise InputError(f"expected mono samples (n,), got shape {x.shape}", field="samples")
    conf = MfccConfig.resolve(config, **cfg)
    k = _Kernel(sr, fps, conf)
    n = frame_count(x.size, sr, fps) if n_frames is None else int(n_frames)
    if n < 0:
        raise InputError(f"n_frames must be >= 0, got {n}", field="n_frames")
    starts = frame_start(np.arange(n), sr, fps)
    need = int(starts[-1]) + k.win if n else 0
    y = np.zeros(max(need, k.pad + x.size))
    y[k.pad: k.pad + x.size] = _preemphasis(x, conf.preemph, 0.0)
    idx = starts[:, None] + np.arange(k.win)[None, :]
    return k(y[idx])


class StreamingMfcc:
    """Incremental MFCC: ``push`` blocks of any size, get the frames they complete.

    Concatenating every ``push`` result and then ``flush()`` gives, frame for frame, what
    :func:`mfcc` gives on the whole clip. With the default one-hop window a frame is ready as
    soon as its hop block has arrived; a longer window adds ``(win - hop) / 2`` samples of latency.
    Not thread-safe: call it from the DSP thread, never from an audio callback.
    """

    def __init__(self, sr: int, fps: float = 60, config: MfccConfig | Mapping[str, Any] | None = None,
                 **cfg: Any):
        conf = MfccConfig.resolve(config, **cfg)
        self.config = conf
        self._k = _Kernel(sr, fps, conf)
        self.sr, self.fps = int(sr), float(fps)
        self.reset()

    @property
    def dim(self) -> int:
        return self.config.numcep

    @property
    def frames_out(self) -> int:
        """Frames emitted so far (the index of the next frame)."""
        return self._t

    def reset(self) -> None:
        self._buf = np.zeros(self._k.pad)  # preemphasised samples from absolute index self._base
        self._base = 0
        self._t = 0
        self._n_in = 0
        self._prev = 0.0

    def _emit(self, limit: int | None) -> np.ndarray:
        end = self._base + self._buf.size
        starts = []
        t = self._t
        while limit is None or t < limit:
            s = int(frame_start(t, self.sr, self.fps))
            if s + self._k.win > end:
                break
            starts.append(s)
            t += 1
        if not starts:
            return np.zeros((0, self.dim))
        idx = np.asarray(starts)[:, None] - self._base + np.arange(self._k.win)[None, :]
        out = self._k(self._buf[idx])
        self._t = t
        keep_from = int(frame_start(t, self.sr, self.fps)) - self._base
        self._buf = self._buf[keep_from:]
        self._base += keep_from
        return out

    def push(self, block: np.ndarray) -> np.ndarray:
        """Feed mono samples; returns the ``(k, D)`` frames completed by them (k may be 0)."""
        x = np.asarray(block, dtype=np.float64).reshape(-1) if np.ndim(block) <= 1 else None
        if x is None:
            raise InputError(f"expected a mono block (n,), got shape {np.shape(block)}", field="block")
        if x.size:
            y = _preemphasis(x, self.config.preemph, self._prev)
            self._prev = float(x[-1])
            self._buf = np.concatenate([self._buf, y])
            self._n_in += x.size
        return self._emit(None)

    def flush(self) -> np.ndarray:
        """Frames still owed for the audio pushed so far, computed on zero padding at the end."""
        n = frame_count(self._n_in, self.sr, self.fps)
        if n <= self._t:
            return np.zeros((0, self.dim))
        last = int(frame_start(n - 1, self.sr, self.fps)) + self._k.win
        short = last - (self._base + self._buf.size)
        if short > 0:
            self._buf = np.concatenate([self._buf, np.zeros(short)])
        return self._emit(n)
