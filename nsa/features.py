"""The audio front end: one feature vector per motion frame, batch and streaming.

Frame ``t`` of a clip is the analysis window centred on the audio of motion frame ``t``: the hop
is ``sr / fps`` samples (800 at 48 kHz and 60 fps) and the window defaults to one hop (the
paper's 800-sample window). A longer window (``win_s``) is centred on the same hop block, with
zeros beyond the ends of the clip. The filterbank, power spectrum and lifter follow
python_speech_features (``get_filterbanks``, ``sigproc.powspec``, ``lifter``); the framing is
ours so that fractional hops (44.1 kHz / 60 fps) and streaming give the same frames.

Front end 2 (``FRONT_END_VERSION``), what every model file records and every loader checks:

* **Band-limited** to what every real channel carries: the mel filterbank and the frame energy
  cover ``lowfreq``–``highfreq`` (100–3800 Hz by default), below the Nyquist rate of 8 kHz
  audio and of every lossy codec's low-pass, so a 16 kHz phone clip is analysed exactly like a
  48 kHz studio one and 8 kHz audio loses nothing the models rely on.
* **Level-independent energy**: column 0 is the band energy (natural log) relative to a noise
  floor tracked causally (the minimum over the last ``floor_window_s``, never below
  ``min_floor_dbfs``), clamped at 0. A gain change moves signal and floor
  together; digital silence and a quiet noise floor both give 0.
* **No absolute level** (``floors = "relative"``, opt-in; the default ``"absolute"`` is front end 2
  as first shipped. Not the default because a noise-gated voice has no noise floor to read against
  and loses its event: docs/results/real_voices.md, "Session 26: L").
  Under ``"absolute"`` two clamps are absolute levels, so quiet recordings (a quiet studio or USB
  microphone, a noise-gated or trimmed clip) read with the gain: the tracked floor never goes
  below ``min_floor_dbfs``, and mel band powers are floored at ``floor`` (1e-10) before the log.
  Under ``"relative"`` neither is: the noise floor tracks any level, and frames holding digital
  silence (``ZERO_RUN_S`` of exact zeros in the window: a gate, a trim, a stream's start; they have
  no noise level of their own) do not count in it, so the first frame after digital silence with a
  level is its own floor (item 6 at any level: front end 2 kept it only for floors at or below
  -70 dBFS) and a floor not known yet (nothing but digital silence in the window) reads 0; the mel
  bands are floored ``BAND_RANGE_DB`` below the recent level (as ``level_floor_db``, which then
  takes the nearer of the two). A gain changes no feature (to rounding); a frame of digital silence
  with nothing heard before it reads 0 in every column, as under front end 2. ``floor`` remains
  only the floor of ``energy = "absolute"``'s absolute reading.
* **No absolute level, except right after digital silence** (``floors = "relative-gated"``, V4,
  opt-in): ``"relative"``'s cepstra everywhere, and its energy column wherever the floor's window
  (the last ``floor_window_s``) holds no frame of digital silence; where it holds one, the energy
  column is ``"absolute"``'s (over front end 2's floor, never below ``min_floor_dbfs``)
  (:class:`SilenceGatedFloor`). A noise gate closes between the sounds it passes, so a gated voice
  reads against the pin throughout and keeps its event; a recording with no digital silence is
  gain-free in every column. Right after digital silence a gain moves the energy column as under
  front end 2, and a noise floor above ``min_floor_dbfs`` there reads over the pin.
* **Level-relative band floor** (``level_floor_db`` > 0, off by default): before the log,
  each mel band is raised to ``level_floor_db`` dB below the recent level (the maximum of the
  mean band power over the last ``level_window_s``, causal, like the noise floor). What lies
  that far below the voice, a noise floor 20 dB down or a room's reverberant tail, reads the
  same as in a studio; the voice's own bands are untouched. Gain-independent, stateless per
  event, so streaming equals batch with no reset.
* **Enhancement** (``denoise`` > 0 and/or ``dereverb_rt60`` > 0, off by default): before the
  log, each mel band's power ``P`` loses a causally tracked noise power and a predicted late
  reverberation: the power gain ``xi / (1 + xi)`` on the decision-directed a priori SNR ``xi``
  against ``denoise * N + R`` (Ephraim & Malah 1984; power subtraction with a smoothed SNR, so
  no musical noise), never below ``-enhance_floor_db`` dB (the spectral floor of Berouti,
  Schwartz & Makhoul 1979). ``N`` is minimum
  statistics per band (Martin 2001): the minimum over the last ``floor_window_s`` of the
  recursively smoothed band power. ``R`` is Lebart, Boucher & Denbigh's (2001) late-reverb
  power, the smoothed noise-free power ``Td`` = 50 ms earlier decayed as a room of
  ``dereverb_rt60`` would decay it, ``exp(-6 ln 10 * Td / RT60)``. The energy column gets the
  same broadband gain. Gain-independent; causal state carried across pushes, so streaming
  equals batch.
* **Cepstral mean and variance normalisation** of columns 1.. (``cmvn = "event"``; off by
  default until the live path resets it per event and carries a prior from the bank): offline over
  the active frames of the clip (one event; frames at least ``active_db`` above the floor),
  live a causal running estimate over the active frames since the last ``reset_cmvn()`` that
  converges to the offline one (:class:`RunningCmvn`). A fixed channel (microphone, room
  colouring) is a constant added to the cepstra: the mean removes it.

``D`` = ``numcep`` (13 by default): column 0 energy, columns 1..12 cepstra c1..c12. No deltas.
The un-normalised ("raw") features are what streaming and batch share exactly.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from python_speech_features.base import get_filterbanks, lifter
from python_speech_features.sigproc import powspec
from scipy.fft import dct

from nsa.errors import InputError, ModelFileError, NewerFileError

# Bump when the same config would give different features; model files carry it.
FRONT_END_VERSION = 2
_DB = 10.0 / np.log(10.0)  # natural log -> dB


@dataclass(frozen=True)
class MfccConfig:
    """The ``[features]`` section of config/model.toml."""

    numcep: int = 13
    nfilt: int = 20
    win_s: float | None = None  # None: one hop (1 / fps)
    nfft: int | None = 2048  # None: the next power of two >= the window
    lowfreq: float = 100.0
    highfreq: float | None = 3800.0  # None: Nyquist (not channel-robust)
    preemph: float = 0.97
    ceplifter: int = 22
    window: str = "hamming"  # "hamming" or "rect"
    # Floor on band energies before the log: -100 dB keeps digital silence finite.
    floor: float = 1e-10
    energy: str = "floor"  # "floor": band energy relative to the tracked floor; "absolute"
    min_floor_dbfs: float = -70.0
    # "absolute": the noise floor never below min_floor_dbfs, mel bands floored at ``floor`` (front end
    # 2 as first shipped); "relative": no absolute level anywhere (gain-free; the module docstring);
    # "relative-gated": "relative" but for floor_window_s after digital silence, where the energy
    # column is "absolute"'s (a noise-gated voice keeps its event)
    floors: str = "absolute"
    floor_window_s: float = 4.0
    cmvn: str = "none"  # "event": normalise cepstra per event (offline) / running (live); "none"
    active_db: float = 10.0  # frames this far above the floor feed the CMVN statistics (+-5 dB ramp)
    level_floor_db: float = 0.0  # > 0: mel bands floored this far below the recent level; 0: off
    level_window_s: float = 4.0  # the recent level: the maximum mean band power over this window (s)
    denoise: float = 0.0  # > 0: over-subtraction factor of the tracked per-band noise power; 0: off
    dereverb_rt60: float = 0.0  # > 0: late reverberation of a room of this RT60 (s) subtracted; 0: off
    enhance_floor_db: float = 10.0  # the enhancement never takes a band more than this far down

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
        conf = cls(**merged)
        if conf.floors not in FLOORS:
            raise InputError(f"unknown floors {conf.floors!r}; expected one of {list(FLOORS)}",
                             field="features.floors")
        if conf.energy not in ("floor", "absolute"):
            raise InputError(f"unknown energy {conf.energy!r}; expected 'floor' or 'absolute'",
                             field="features.energy")
        if not (np.isfinite(conf.level_floor_db) and conf.level_floor_db >= 0):
            raise InputError(f"expected level_floor_db >= 0 dB (0: off), got {conf.level_floor_db!r}",
                             field="features.level_floor_db")
        for key in ("denoise", "dereverb_rt60", "enhance_floor_db"):
            value = getattr(conf, key)
            if not (np.isfinite(value) and value >= 0):
                raise InputError(f"expected {key} >= 0 (0: off), got {value!r}", field=f"features.{key}")
        if conf.cmvn not in ("event", "none"):
            raise InputError(f"unknown cmvn {conf.cmvn!r}; expected 'event' or 'none'",
                             field="features.cmvn")
        if conf.window not in WINDOWS:  # here too, not only in the kernel: a model file's record is read here
            raise InputError(f"unknown window {conf.window!r}; expected 'hamming' or 'rect'",
                             field="features.window")
        return conf


# The ``floors`` values (the module docstring): front end 2 as first shipped, V3, V4.
FLOORS = ("absolute", "relative", "relative-gated")
WINDOWS = ("hamming", "rect")


# Options added after front end 2's first model files, with the values those files ran with (off):
# recorded only when they differ from these, so a file made before them and one made now with them
# off carry the same record (and the caches keyed by it stay valid); a file without them reads them
# as these. Fixed values, not MfccConfig's current defaults: a default turned on in the code must
# show in the record (a new cache key) and must not be read into an old file.
_LATER_OPTIONS: dict[str, Any] = {"level_floor_db": 0.0, "level_window_s": 4.0, "denoise": 0.0,
                                  "dereverb_rt60": 0.0, "enhance_floor_db": 10.0, "floors": "absolute"}


def front_end_record(cfg: MfccConfig) -> dict[str, Any]:
    """What a model file stores about its front end (``features`` metadata)."""
    rec = asdict(cfg)
    for key, off in _LATER_OPTIONS.items():
        if rec[key] == off:
            del rec[key]
    return {**rec, "front_end": FRONT_END_VERSION}


# What rebuilds a file of another front end, said by each loader (a bank, a classifier, a profile).
RETRAIN = "retrain it with this nsa"


def check_layout(cfg: MfccConfig, sr: int | None = None, fps: float | None = None) -> None:
    """What the feature kernel would refuse at the first frame, checked when a file is read so the
    error can name the file: the options' combinations (``numcep`` above ``nfilt``, a band whose low
    edge is not below its high edge) and, with the audio's ``sr`` and ``fps``, the window, ``nfft``
    and the band against that rate's Nyquist frequency. An ``InputError`` naming the field."""
    if cfg.numcep > cfg.nfilt:
        raise InputError(f"numcep {cfg.numcep} exceeds nfilt {cfg.nfilt}", field="features.numcep")
    if cfg.highfreq is not None and not cfg.lowfreq < cfg.highfreq:
        raise InputError(f"band {cfg.lowfreq:g}-{cfg.highfreq:g} Hz: lowfreq must be below highfreq",
                         field="features.lowfreq")
    if sr is not None:
        _Kernel(sr, 60.0 if fps is None else fps, cfg)  # its own checks, at this rate


def check_front_end(meta: Mapping[str, Any] | None, path: Any = None, rebuild: str = RETRAIN,
                    sr: Any = None, fps: Any = None) -> MfccConfig:
    """The config recorded in a model file's ``features`` metadata, or a one-line refusal when
    the file was made with another front end (its features cannot be reproduced here), ending in
    ``rebuild`` (the command that rebuilds this kind of file). A file of a later front end, with an
    option this nsa does not know, or with a value of a known option this nsa does not know (a
    later ``floors``, a range widened later) was made by a newer nsa: the line says to upgrade, or
    rebuild. A value no nsa writes (another type, a non-finite number) is a damaged record. With
    the file's ``sr`` and ``fps`` the settings are also checked against that rate (``check_layout``):
    what this nsa cannot compute is refused here, naming the file, not at the first frame."""
    if meta is not None and not isinstance(meta, Mapping):
        raise ModelFileError(f"expected the front-end settings as a table, got {type(meta).__name__}",
                             path=path, field="features")
    meta = dict(meta or {})
    version = meta.pop("front_end", 1)
    if not _is_int(version):
        raise ModelFileError(f"unreadable front-end settings (front_end {version!r}: expected a version number): "
                             f"{rebuild}", path=path, field="features.front_end")
    if version > FRONT_END_VERSION:
        raise NewerFileError(f"made by a newer nsa (audio front end {version}; this one computes front end "
                             f"{FRONT_END_VERSION}): upgrade nsa, or {rebuild}", path=path, field="features")
    if version != FRONT_END_VERSION:
        raise ModelFileError(f"trained with audio front end {version}, this nsa computes front end "
                             f"{FRONT_END_VERSION}: {rebuild}", path=path, field="features")
    unknown = sorted(set(meta) - set(asdict(MfccConfig())))
    if unknown:
        raise NewerFileError(f"made by a newer nsa (front-end option(s) {unknown} unknown here): upgrade nsa, "
                             f"or {rebuild}", path=path, field="features")
    for key, value in meta.items():
        expected = _option_kind_error(key, value)
        if expected:
            raise ModelFileError(f"unreadable front-end settings ({key} {value!r}: expected {expected}): {rebuild}",
                                 path=path, field=f"features.{key}")
    try:
        cfg = MfccConfig.from_mapping({**_LATER_OPTIONS, **meta})
    except InputError as e:
        key = (e.field or "").removeprefix("features.")
        if key in meta:  # a value of the right kind this nsa refuses: a newer nsa's (the kinds are checked above)
            raise NewerFileError(f"made by a newer nsa (front-end option {key} = {meta[key]!r} unknown here): "
                                 f"upgrade nsa, or {rebuild}", path=path, field=f"features.{key}") from e
        raise ModelFileError(f"unreadable front-end settings ({e}): {rebuild}", path=path, field="features") from e
    rate = sr if _is_int(sr) and sr > 0 else None  # a malformed rate is the record's own error, said later
    frames = float(fps) if isinstance(fps, (int, float)) and not isinstance(fps, bool) and fps > 0 else None
    try:
        check_layout(cfg, rate, frames)
    except InputError as e:
        where = "" if rate is None else f" at {rate} Hz, {frames or 60:g} fps"
        raise ModelFileError(f"front-end settings this nsa cannot compute{where} ({str(e).removeprefix(f'{e.field}: ')}): "
                             f"a newer nsa's file? upgrade nsa; else {rebuild}", path=path,
                             field=e.field or "features") from e
    return cfg


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _option_kind_error(key: str, value: Any) -> str | None:
    """What option ``key``'s value must be in any nsa's record (its MfccConfig field's type), when
    ``value`` is not that; None when it is. A later nsa may add values (a ``floors`` name, a wider
    range) but writes each option as the same kind, and never a non-finite number (every numeric
    option is a finite size, rate or level), so another kind is damage, not a newer file."""
    kinds = typing.get_args(_FIELD_TYPES[key]) or (_FIELD_TYPES[key],)
    nullable = type(None) in kinds
    if value is None and nullable:
        return None
    if str in kinds:
        ok, want = isinstance(value, str), "a name"
    elif float in kinds:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        want = "a finite number"
    else:
        ok, want = _is_int(value), "a whole number"
    return None if ok else want + (" or null" if nullable else "")


_FIELD_TYPES: dict[str, Any] = typing.get_type_hints(MfccConfig)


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


# floors = "relative": a window holding this much exact digital silence (a noise gate, a trimmed
# clip, a stream's start) has no noise level of its own. 1 ms of zeros never happens by chance in
# audio with any noise in it (a 16-bit noise of 0.5 LSB RMS is zero 68 % of the time: 48 zeros in a
# row at 48 kHz once in ~10^8 windows), while a frame that is mostly digital silence would make
# the tracked floor as low as its few live samples and every later frame an event.
ZERO_RUN_S = 0.001
# floors = "relative": mel bands are floored this far below the recent level (the maximum mean band
# power over level_window_s), where front end 2 floors them at 1e-10. 1e-10 lies 69 dB below the
# default corpus's median take level (its maximum mean band power; p10-p90 56-81 dB: a level
# statistic, docs/results/real_voices.md "Session 26: L"), so a take at the corpus's level reads
# about as before, and a quiet frame's bands read the same at any gain; what lies further below
# the voice than this reads flat (silence stays finite and says nothing about the spectrum).
BAND_RANGE_DB = 70.0


class _Kernel:
    """Frames -> (log band energy, cepstra, digital silence); shared by batch and streaming."""

    def __init__(self, sr: int, fps: float, cfg: MfccConfig):
        self.sr, self.fps, self.cfg = int(sr), float(fps), cfg
        self.win, self.pad, self.nfft = _layout(self.sr, self.fps, cfg)
        if cfg.window not in WINDOWS:
            raise InputError(f"unknown window {cfg.window!r}; expected 'hamming' or 'rect'",
                             field="features.window")
        self.window = np.hamming(self.win) if cfg.window == "hamming" else np.ones(self.win)
        if cfg.numcep > cfg.nfilt:  # also in check_layout, which reading a file runs
            raise InputError(f"numcep {cfg.numcep} exceeds nfilt {cfg.nfilt}", field="features.numcep")
        hi = cfg.highfreq if cfg.highfreq is not None else self.sr / 2
        if not 0 <= cfg.lowfreq < hi <= self.sr / 2:
            raise InputError(f"band {cfg.lowfreq:g}-{hi:g} Hz does not fit below the Nyquist "
                             f"rate of {self.sr} Hz audio", field="features.highfreq")
        self.fb = get_filterbanks(cfg.nfilt, self.nfft, self.sr, cfg.lowfreq, hi)
        if (self.fb.sum(axis=1) == 0).any():
            raise InputError(f"{cfg.nfilt} filters are too narrow for nfft {self.nfft} in "
                             f"{cfg.lowfreq:g}-{hi:g} Hz; use fewer filters or a larger nfft",
                             field="features.nfilt")
        # Band energy as mean power per sample (Parseval: one-sided bins count twice), so that
        # min_floor_dbfs means dB relative to a full-scale signal whatever the window and nfft.
        # The frames arrive pre-emphasised; dividing by the pre-emphasis response gives the band
        # power of the signal itself (-3 dBFS for a full-scale sine at any frequency in the band).
        f = np.arange(self.nfft // 2 + 1) * self.sr / self.nfft
        pre = np.abs(1.0 - cfg.preemph * np.exp(-2j * np.pi * f / self.sr)) ** 2
        self.band = ((f >= cfg.lowfreq) & (f <= hi)) * 2.0 / (self.nfft * float(np.sum(self.window ** 2)) * pre)

    def state(self) -> KernelState:
        """Fresh causal state for ``__call__`` (one per stream or clip)."""
        c = self.cfg
        enhance = Enhancer(self.fps, c) if c.denoise > 0 or c.dereverb_rt60 > 0 else None
        return KernelState(RunningLevel(self.fps, c.level_window_s), enhance)

    def __call__(self, frames: np.ndarray, state: KernelState | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(log band energy, cepstra, which frames hold digital silence) of ``frames``; ``state``
        carries the recent level and the enhancement across calls (needed when either is on, and
        with ``floors = "relative"``). The last is None with ``floors = "absolute"``."""
        c = self.cfg
        if frames.shape[0] == 0:
            return np.zeros(0), np.zeros((0, c.numcep)), np.zeros(0, bool)
        if c.floors != "absolute":  # "relative" and "relative-gated" share the gain-free kernel
            assert state is not None, "floors = 'relative' needs the kernel's state"
            return self._relative(frames, state)
        pspec = powspec(frames * self.window, self.nfft) * self.nfft  # |X|^2
        energy = np.maximum(pspec @ self.band, c.floor)
        bands = np.maximum(pspec @ self.fb.T / self.nfft, c.floor)
        if state is not None and state.enhance is not None:
            clean = state.enhance.push(bands)
            energy = np.maximum(energy * clean.sum(axis=1) / bands.sum(axis=1), c.floor)
            bands = np.maximum(clean, c.floor)
        if c.level_floor_db > 0:
            assert state is not None, "level_floor_db needs the kernel's state"
            recent = state.level.push(np.log(bands.mean(axis=1)))
            bands = np.maximum(bands, np.exp(recent - c.level_floor_db / _DB)[:, None])
        return np.log(energy), self._cepstra(bands), None

    def _cepstra(self, bands: np.ndarray) -> np.ndarray:
        feat = dct(np.log(bands), type=2, axis=1, norm="ortho")[:, : self.cfg.numcep]
        return lifter(feat, self.cfg.ceplifter)

    def _relative(self, frames: np.ndarray, state: KernelState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``floors = "relative"``: every floor is a level of the clip itself, so a gain moves the
        log powers by one constant and the cepstra and the floor-relative energy not at all."""
        c = self.cfg
        pspec = powspec(frames * self.window, self.nfft) * self.nfft
        energy = pspec @ self.band
        bands = pspec @ self.fb.T / self.nfft
        with np.errstate(divide="ignore"):  # a frame of digital silence: log 0 = -inf, no level
            recent = state.level.push(np.log(bands.mean(axis=1)))
        # 0 where nothing but digital silence has been heard within the window: such a frame's bands
        # stay 0 and it reads a flat spectrum (cepstra 0), as digital silence did under front end 2
        lo = np.exp(recent - BAND_RANGE_DB / _DB)[:, None]
        bands = np.maximum(bands, lo)
        if state.enhance is not None:
            clean = state.enhance.push(bands)
            total = bands.sum(axis=1)
            energy = energy * np.divide(clean.sum(axis=1), total, out=np.zeros_like(total), where=total > 0)
            bands = np.maximum(clean, lo)
        if c.level_floor_db > 0:
            bands = np.maximum(bands, np.exp(recent - c.level_floor_db / _DB)[:, None])
        live = bands > 0  # a row is all live or all silent (lo > 0 wherever any band is)
        feat = self._cepstra(np.where(live, bands, 1.0))
        with np.errstate(divide="ignore"):
            log_e = np.log(energy)
        return log_e, feat, _holds_digital_silence(frames, int(round(ZERO_RUN_S * self.sr))) | (energy == 0)


def _holds_digital_silence(frames: np.ndarray, run: int) -> np.ndarray:
    """Per frame: does it hold ``run`` or more exact zeros in a row? (``(n, win)`` -> ``(n,)``)"""
    run = max(1, min(run, frames.shape[1]))
    zeros = np.zeros((frames.shape[0], frames.shape[1] + 1), dtype=np.int32)
    np.cumsum(frames == 0, axis=1, out=zeros[:, 1:])
    return np.asarray(((zeros[:, run:] - zeros[:, :-run]) == run).any(axis=1))


class _SlidingExtreme:
    """The minimum (or maximum) over the last ``window_s`` of frames, causal: ``push`` returns
    it for each new frame, the frame itself included."""

    _largest = False

    def __init__(self, fps: float, window_s: float):
        self.n = max(1, int(round(window_s * fps)))
        self.reset()

    def reset(self) -> None:
        self._hist: np.ndarray | None = None

    def push(self, x: np.ndarray) -> np.ndarray:
        return self._extreme(x)

    def _extreme(self, x: np.ndarray) -> np.ndarray:
        """Along axis 0 (frames); any further axes (bands) are tracked independently."""
        x = np.asarray(x, dtype=float)
        if x.shape[0] == 0:
            return np.zeros(x.shape)
        hist = self._hist if self._hist is not None else np.zeros((0,) + x.shape[1:])
        h = np.concatenate([hist, x])
        k = hist.shape[0]
        # Sliding extreme over the window ending at each new frame: an (m, ..., n) strided view.
        pad = -np.inf if self._largest else np.inf
        padded = np.concatenate([np.full((max(0, self.n - 1 - k),) + x.shape[1:], pad), h])
        view = np.lib.stride_tricks.sliding_window_view(padded, self.n, axis=0)[-x.shape[0]:]
        self._hist = h[-(self.n - 1):] if self.n > 1 else h[:0]
        return view.max(axis=-1) if self._largest else view.min(axis=-1)


class NoiseFloor(_SlidingExtreme):
    """Causal noise-floor tracker on log band energy (natural log): the minimum over the last
    ``window_s`` of frames (minimum statistics), never below ``min_dbfs``. An event shorter than
    the window leaves the floor where the quiet before it put it; a background that really got
    louder is the floor after one window. ``push`` returns the floor for each frame, the frame
    itself included; frames marked ``silent`` (digital silence: no level) do not count, and where
    no other frame lies in the window the floor is +inf (unknown)."""

    def __init__(self, fps: float, min_dbfs: float = -70.0, window_s: float = 4.0):
        self.min = float(min_dbfs) / _DB
        super().__init__(fps, window_s)

    def push(self, log_e: np.ndarray, silent: np.ndarray | None = None) -> np.ndarray:
        x = np.asarray(log_e, dtype=float) if silent is None else np.where(silent, np.inf, log_e)
        return np.maximum(self._extreme(x), self.min)


class RunningLevel(_SlidingExtreme):
    """The recent level for ``level_floor_db``: the maximum log mean band power (natural log)
    over the last ``window_s`` of frames, causal."""

    _largest = True


@dataclass
class KernelState:
    """What the kernel carries from one block of frames to the next."""

    level: RunningLevel
    enhance: Enhancer | None


class Enhancer:
    """The enhancement stage's causal state (see the module docstring): per-band smoothed power,
    its minimum statistics (the noise) and the last ``Td`` frames of noise-free power (the
    source of the late reverberation). ``push`` maps band powers ``(k, nfilt)`` to enhanced ones."""

    SMOOTH = 0.7  # recursive smoothing of the band power per 16.7 ms frame (a ~50 ms time constant)
    TD_S = 0.05  # Lebart's delay between the direct sound and the late reverberation
    DD = 0.9  # decision-directed weight of the last frame's clean estimate (0.98 at 10 ms hops)

    def __init__(self, fps: float, cfg: MfccConfig):
        self.alpha = float(cfg.denoise)
        self.lag = max(1, int(round(self.TD_S * fps)))
        # power decay over Td in a room of this RT60 (60 dB in RT60 s)
        self.decay = math.exp(-6.0 * math.log(10.0) * self.lag / fps / cfg.dereverb_rt60) \
            if cfg.dereverb_rt60 > 0 else 0.0
        self.gain_floor = 10.0 ** (-cfg.enhance_floor_db / 10.0)
        self.noise = _SlidingExtreme(fps, cfg.floor_window_s)
        self._smoothed: np.ndarray | None = None  # the last frame's smoothed power
        self._past = np.zeros((self.lag, cfg.nfilt))  # noise-free smoothed power of the last lag frames
        self._last_clean: np.ndarray | None = None  # the last frame's enhanced power

    def push(self, bands: np.ndarray) -> np.ndarray:
        a = self.SMOOTH
        S = np.empty_like(bands)
        prev = bands[0] if self._smoothed is None else self._smoothed
        for i, p in enumerate(bands):  # few bands: a per-frame recursion is cheap
            prev = a * prev + (1.0 - a) * p
            S[i] = prev
        self._smoothed = prev
        N = self.noise.push(S) if self.alpha > 0 else np.zeros_like(S)
        free = np.maximum(S - N, 0.0)
        history = np.concatenate([self._past, free])
        self._past = history[-self.lag:]
        R = self.decay * history[: len(bands)]
        # The power gain xi / (1 + xi) on the decision-directed a priori SNR xi (Ephraim & Malah
        # 1984) against the noise and the late reverberation: power subtraction's gain with the
        # SNR smoothed by the last frame's clean estimate, where power subtraction's own estimate
        # flickers wherever a band's voice is near the noise (musical noise).
        D = np.maximum(self.alpha * N + R, 1e-300)
        ml = np.maximum(bands / D - 1.0, 0.0)
        out = np.empty_like(bands)
        last = self._last_clean
        for i in range(len(bands)):
            xi = ml[i] if last is None else self.DD * last / D[i] + (1.0 - self.DD) * ml[i]
            out[i] = np.maximum(xi / (1.0 + xi), self.gain_floor) * bands[i]
            last = out[i]
        self._last_clean = last
        return out


class _RecentSilence(_SlidingExtreme):
    """1 where a frame of the last ``window_s`` held digital silence (a sliding maximum of the mark)."""

    _largest = True


class SilenceGatedFloor:
    """The energy column's floor with ``floors = "relative-gated"``: where the last ``window_s`` of
    frames (the floor's own window, the frame itself included) hold a frame of digital silence, front
    end 2's floor (the minimum of the band energy floored at ``floor``, never below ``min_dbfs``: the
    pin a gated voice reads against); elsewhere ``"relative"``'s (the minimum, no absolute level).

    A noise gate closes between the sounds it passes, so a gated voice never leaves the span and its
    column is front end 2's throughout (``"relative"``'s floor there is the voice's own quietest
    passed frame: no event). A recording with no digital silence never enters it and no gain moves
    its column. Inside the span front end 2's artefacts stay: the column moves with a gain, and a
    noise floor above ``min_dbfs`` right after digital silence reads over the pin (item 6 above
    -70 dBFS is then the detector's). ``push`` is causal, so streaming equals batch."""

    def __init__(self, fps: float, min_dbfs: float, window_s: float, floor: float):
        self.relative = NoiseFloor(fps, -math.inf, window_s)
        self.pinned = NoiseFloor(fps, min_dbfs, window_s)
        self.recent_silence = _RecentSilence(fps, window_s)
        self.log_floor = math.log(floor)

    def push(self, log_e: np.ndarray, silent: np.ndarray | None) -> np.ndarray:
        assert silent is not None, "floors = 'relative-gated' needs the kernel's digital-silence mark"
        relative = self.relative.push(log_e, silent)
        pinned = self.pinned.push(np.maximum(log_e, self.log_floor))  # front end 2's band energy and floor
        after_silence = self.recent_silence.push(silent.astype(float)) > 0
        return np.where(after_silence, pinned, relative)


def _energy_column(log_e: np.ndarray, silent: np.ndarray | None, floor: NoiseFloor | SilenceGatedFloor,
                   cfg: MfccConfig) -> np.ndarray:
    if cfg.energy == "absolute":  # an absolute reading: ``floor`` keeps digital silence finite
        return np.maximum(log_e, math.log(cfg.floor))
    # -inf (digital silence, or a floor not known yet: +inf) reads 0, at the floor
    return np.maximum(log_e - floor.push(log_e, silent), 0.0)


def _noise_floor(fps: float, cfg: MfccConfig) -> NoiseFloor | SilenceGatedFloor:
    """The energy column's tracker: no minimum with ``floors = "relative"`` (digital silence is
    skipped instead, so a noise floor after it is its own floor at any level); front end 2's after
    digital silence and that one elsewhere with ``"relative-gated"``."""
    if cfg.floors == "relative-gated":
        return SilenceGatedFloor(fps, cfg.min_floor_dbfs, cfg.floor_window_s, cfg.floor)
    return NoiseFloor(fps, -math.inf if cfg.floors == "relative" else cfg.min_floor_dbfs, cfg.floor_window_s)


# Batch frames are computed this many at a time, so that a clip's memory is its features, not its
# spectra: one call over the whole clip held every frame's window and power spectrum (2.8 MB per
# second of 48 kHz audio, 2 GB for a ten-minute `nsa replay`). A multiple of 64, so that the FFT's
# and BLAS's grouping of rows (by 2 to 16) falls on the same frames as in one call: every value is
# bit for bit the one-call value (an odd size such as 777 is not, by one ulp;
# tests/nsa/test_features_windowed.py). A few frames' state (floors, levels) crosses windows as
# it crosses a stream's blocks.
WINDOW_FRAMES = 1024


def _windows(n: int, window: int) -> range:
    if window <= 0 or window % 64:
        raise InputError(f"window must be a positive multiple of 64 frames, got {window}", field="window")
    return range(0, n, window)


def _frames(x: np.ndarray, starts: np.ndarray, win: int, pad: int, preemph: float) -> np.ndarray:
    """The pre-emphasised analysis windows ``(len(starts), win)`` at ``starts`` (in the clip padded
    by ``pad`` zeros in front and zeros after its end), from the samples they cover alone: each
    sample's pre-emphasis reads the sample before it, as over the whole clip."""
    lo, hi = int(starts[0]), int(starts[-1]) + win
    seg = np.zeros(hi - lo)
    a, b = max(lo - pad, 0), min(hi - pad, x.size)
    if a < b:
        prev = float(x[a - 1]) if a > 0 else 0.0
        seg[a + pad - lo: b + pad - lo] = _preemphasis(np.asarray(x[a:b], dtype=np.float64), preemph, prev)
    return seg[(starts - lo)[:, None] + np.arange(win)[None, :]]


def _raw(samples: np.ndarray, sr: int, fps: float, n_frames: int | None, cfg: MfccConfig,
         window: int = WINDOW_FRAMES) -> np.ndarray:
    x = np.asarray(samples)  # converted window by window (_frames): no float64 copy of the clip
    if x.ndim != 1:
        raise InputError(f"expected mono samples (n,), got shape {x.shape}", field="samples")
    k = _Kernel(sr, fps, cfg)
    n = frame_count(x.size, sr, fps) if n_frames is None else int(n_frames)
    if n < 0:
        raise InputError(f"n_frames must be >= 0, got {n}", field="n_frames")
    state, floor = k.state(), _noise_floor(fps, cfg)
    out = np.zeros((n, cfg.numcep))
    for t0 in _windows(n, window):
        t1 = min(n, t0 + window)
        starts = frame_start(np.arange(t0, t1), sr, fps)
        log_e, feat, silent = k(_frames(x, starts, k.win, k.pad, cfg.preemph), state)
        feat[:, 0] = _energy_column(log_e, silent, floor, cfg)
        out[t0:t1] = feat
    return out


# --- cepstral mean and variance normalisation ---------------------------------------------------
_MIN_ACTIVE = 3
_VAR_FLOOR = 1e-4


def frame_weights(A: np.ndarray, cfg: MfccConfig) -> np.ndarray:
    """How much each frame counts in the CMVN statistics: 0 up to ``active_db - 5`` dB above the
    floor, 1 from ``active_db + 5`` dB, linear between (a soft threshold, so a frame hovering at
    the threshold cannot swing the statistics); uniform if the clip has less than three frames'
    worth of activity."""
    w = np.clip((A[:, 0] * _DB - (cfg.active_db - 5.0)) / 10.0, 0.0, 1.0)
    return w if w.sum() >= _MIN_ACTIVE else np.ones(len(A))


def cmvn_stats(A_raw: np.ndarray, cfg: MfccConfig) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) of the cepstra (columns 1..) over the clip's active frames: one event."""
    if len(A_raw) == 0:
        return np.zeros(A_raw.shape[1] - 1), np.ones(A_raw.shape[1] - 1)
    w = frame_weights(A_raw, cfg)
    C = A_raw[:, 1:]
    m = w @ C / w.sum()
    return m, np.sqrt(np.maximum(w @ (C * C) / w.sum() - m * m, _VAR_FLOOR))


def apply_cmvn(A_raw: np.ndarray, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
    out = np.array(A_raw, dtype=np.float64, copy=True)
    out[:, 1:] = (out[:, 1:] - mean) / std
    return out


def normalise(A_raw: np.ndarray, cfg: MfccConfig) -> np.ndarray:
    """Raw front-end frames of one event -> the models' features (per-event CMVN if configured)."""
    if cfg.cmvn == "none" or len(A_raw) == 0:
        return np.asarray(A_raw, dtype=np.float64)
    return apply_cmvn(A_raw, *cmvn_stats(A_raw, cfg))


class RunningCmvn:
    """Causal CMVN: statistics of the event's frames seen since ``reset()``, weighted as
    :func:`cmvn_stats` weighs them (:func:`frame_weights`; uniform until three frames' worth of
    activity has arrived), so with ``prior_frames=0`` the estimate after an event's last frame is exactly the
    offline one.

    The estimate leans on a prior (the previous event's statistics, or the given ``prior``) with
    the weight of ``prior_frames`` frames, so the first frames of an event are not divided by a
    variance of almost nothing; the prior's share shrinks as ``prior_frames / (prior_frames + n)``.
    With no prior at all the first frames are clipped to +-``CLIP`` standard deviations.
    """

    CLIP = 8.0

    def __init__(self, cfg: MfccConfig, prior: tuple[np.ndarray, np.ndarray] | None = None,
                 prior_frames: float = 10.0):
        self.cfg = cfg
        self.prior_frames = float(prior_frames)
        self._prior = None if prior is None else (np.asarray(prior[0], float),
                                                  np.asarray(prior[1], float) ** 2)
        self.reset()

    def reset(self) -> None:
        """A new event: the statistics so far become its prior."""
        own = self._own() if hasattr(self, "_acc") else None
        if own is not None:
            n, s, s2 = own
            m = s / n
            self._prior = (m, np.maximum(s2 / n - m * m, _VAR_FLOOR))
        # [active frames, all frames]: (count, sum, sum of squares); the sums become arrays
        self._acc: list[list[Any]] = [[0, 0.0, 0.0], [0, 0.0, 0.0]]

    def _own(self) -> tuple[Any, Any, Any] | None:
        act, every = self._acc
        pick = act if act[0] >= _MIN_ACTIVE else every
        return (pick[0], pick[1], pick[2]) if pick[0] else None

    def stats(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Current (mean, std) estimate, or None when nothing at all is known yet."""
        own = self._own()
        w = self.prior_frames if self._prior is not None else 0.0
        if own is None and w == 0:
            return None
        n, s, s2 = own if own is not None else (0, 0.0, 0.0)
        if w and self._prior is not None:
            pm, pv = self._prior
            n, s, s2 = n + w, s + w * pm, s2 + w * (pv + pm * pm)
        m = np.asarray(s / n, dtype=np.float64)
        return m, np.sqrt(np.maximum(s2 / n - m * m, _VAR_FLOOR))

    def push(self, A_raw: np.ndarray) -> np.ndarray:
        """Normalise raw frames ``(k, D)``, each with the estimate that includes it."""
        out = np.array(A_raw, dtype=np.float64, copy=True)
        w = np.clip((out[:, 0] * _DB - (self.cfg.active_db - 5.0)) / 10.0, 0.0, 1.0)
        for i in range(len(out)):
            c = out[i, 1:].copy()
            for acc, wi in ((self._acc[0], w[i]), (self._acc[1], 1.0)):
                if wi > 0:
                    acc[0] += wi
                    acc[1] = acc[1] + wi * c
                    acc[2] = acc[2] + wi * c * c
            est = self.stats()
            assert est is not None  # this frame was just counted
            m, sd = est
            out[i, 1:] = np.clip((c - m) / sd, -self.CLIP, self.CLIP) if self._prior is None else (c - m) / sd
        return out


def mfcc(samples: np.ndarray, sr: int, fps: float = 60, n_frames: int | None = None,
         config: MfccConfig | Mapping[str, Any] | None = None, *, raw: bool = False,
         **cfg: Any) -> np.ndarray:
    """Front-end features of a mono clip (one event), one row per motion frame: ``(n_frames,
    numcep)`` float64. ``raw=True`` skips the per-event CMVN (what streaming reproduces exactly).

    ``n_frames`` defaults to :func:`frame_count`; more frames than the clip covers are computed
    on zero padding, so audio and motion of a take can be given the same length.
    """
    conf = MfccConfig.resolve(config, **cfg)
    A = _raw(samples, sr, fps, n_frames, conf)
    return A if raw else normalise(A, conf)


def digital_silence(samples: np.ndarray, sr: int, fps: float = 60, n_frames: int | None = None,
                    config: MfccConfig | Mapping[str, Any] | None = None, **cfg: Any) -> np.ndarray:
    """Per frame of :func:`mfcc` (the same frames): does its window hold ``ZERO_RUN_S`` of exact
    zeros? What the event detector reads as a mute (``nsa.live.events``); under ``floors =
    "absolute"`` no feature depends on it. ``StreamingMfcc.silent`` is the streaming twin."""
    conf = MfccConfig.resolve(config, **cfg)
    x = np.asarray(samples)  # converted window by window (_frames)
    if x.ndim != 1:
        raise InputError(f"expected mono samples (n,), got shape {x.shape}", field="samples")
    win, pad, _ = _layout(sr, fps, conf)
    n = frame_count(x.size, sr, fps) if n_frames is None else int(n_frames)
    if n < 0:
        raise InputError(f"n_frames must be >= 0, got {n}", field="n_frames")
    out = np.zeros(n, dtype=bool)
    for t0 in _windows(n, WINDOW_FRAMES):  # as mfcc's frames: bounded by the window, not the clip
        t1 = min(n, t0 + WINDOW_FRAMES)
        starts = frame_start(np.arange(t0, t1), sr, fps)
        out[t0:t1] = _holds_digital_silence(_frames(x, starts, win, pad, conf.preemph),
                                            int(round(ZERO_RUN_S * sr)))
    return out


class StreamingMfcc:
    """Incremental front end: ``push`` blocks of any size, get the frames they complete.

    With ``normalise=False``, concatenating every ``push`` result and then ``flush()`` gives,
    frame for frame, what ``mfcc(..., raw=True)`` gives on the whole clip. By default the
    cepstra are normalised by :class:`RunningCmvn` (call ``reset_cmvn()`` at an event onset).
    With the default one-hop window a frame is ready as soon as its hop block has arrived; a
    longer window adds ``(win - hop) / 2`` samples of latency.
    Not thread-safe: call it from the DSP thread, never from an audio callback.
    """

    def __init__(self, sr: int, fps: float = 60, config: MfccConfig | Mapping[str, Any] | None = None,
                 *, normalise: bool = True, cmvn_prior: tuple[np.ndarray, np.ndarray] | None = None,
                 **cfg: Any):
        conf = MfccConfig.resolve(config, **cfg)
        self.config = conf
        self._k = _Kernel(sr, fps, conf)
        self.sr, self.fps = int(sr), float(fps)
        self._normalise = normalise and conf.cmvn == "event"
        self._cmvn_prior = cmvn_prior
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
        self._floor = _noise_floor(self.fps, self.config)
        self._state = self._k.state()
        self.cmvn = RunningCmvn(self.config, self._cmvn_prior)
        self._marks_of: np.ndarray = np.zeros(0, dtype=bool)  # the last frames returned, or their marks

    @property
    def silent(self) -> np.ndarray:
        """Which of the frames the last ``push``/``flush`` returned hold digital silence (as
        :func:`digital_silence`): the event detector's mutes. Computed when asked (they are opt-in);
        no feature value depends on it under ``floors = "absolute"``."""
        if self._marks_of.ndim == 1:
            return self._marks_of
        return _holds_digital_silence(self._marks_of, int(round(ZERO_RUN_S * self.sr)))

    def reset_cmvn(self) -> None:
        """An event starts: its cepstra are normalised by its own statistics from here on."""
        self.cmvn.reset()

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
            self._marks_of = np.zeros(0, dtype=bool)
            return np.zeros((0, self.dim))
        idx = np.asarray(starts)[:, None] - self._base + np.arange(self._k.win)[None, :]
        frames = self._buf[idx]
        log_e, out, silent = self._k(frames, self._state)
        self._marks_of = frames if silent is None else silent
        out[:, 0] = _energy_column(log_e, silent, self._floor, self.config)
        self._t = t
        keep_from = int(frame_start(t, self.sr, self.fps)) - self._base
        self._buf = self._buf[keep_from:]
        self._base += keep_from
        return self.cmvn.push(out) if self._normalise else out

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
            self._marks_of = np.zeros(0, dtype=bool)
            return np.zeros((0, self.dim))
        last = int(frame_start(n - 1, self.sr, self.fps)) + self._k.win
        short = last - (self._base + self._buf.size)
        if short > 0:
            self._buf = np.concatenate([self._buf, np.zeros(short)])
        return self._emit(n)
