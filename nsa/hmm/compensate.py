"""Model-side compensation of a model's audio for a room and a background noise (issue 9).

avhmm+ (``[synth.plus]``: scope "all", no state prior) makes the face from the model's
*training frames*: each frame's audio neighbourhood is matched against the training frames'
neighbourhoods, and the chosen frames' motion is rendered. A room or a noise changes the clip's
audio, not the training frames', so a reverberant tail in a pause matches training frames of
voice and the face moves where the capture rests. The textbook answer for HMM systems is to
bring the models to the condition rather than the audio back (parallel model combination, Gales
& Young 1996; Hirsch & Finster 2008 for reverberation); here the models' own exemplars are whole
training sequences, so the compensation is done on them, frame by frame, and the audio Gaussians
follow by single-pass retraining on the same state labels:

* **Features -> floor-relative mel power.** Column 0 is the band energy over the tracked noise
  floor (natural log), columns 1.. the liftered cepstra of the log mel bands (``nsa.features``).
  Un-liftered and inverted (orthonormal DCT, the truncated coefficients zero) they give each
  band's share of the frame's power, and ``exp(column 0)`` the power itself in units of the floor.
* **Reverberation** (Hirsch & Finster's frame model): the reverberant frame's power is the frame's
  plus the exponentially decaying sum of the earlier frames', ``P'_t = sum_k a^k P_{t-k}``,
  ``a = exp(-6 ln 10 / (fps RT60))`` (a room decays 60 dB in RT60), per training take.
* **Noise** (PMC's log-add): ``P' = P + g N``, ``N`` the clip's own noise spectrum (its quietest
  frames) with unit power, ``g`` its power in units of the training frames' floor.
* **Back to features**: the energy floor is tracked again as the front end tracks it, and only the
  *change* of each feature is added to the stored one, so that no condition leaves the training
  frames bit for bit as they are.

The condition is chosen per event over a small grid (``Compensation``) by the nearest-neighbour
likelihood of the event under the top model's compensated exemplars, in the space avhmm+ matches
in, with a BIC penalty of ``0.5 k ln T`` nats against no compensation (``k`` the condition's
non-zero parameters, ``T`` the event's frames; Schwarz 1978); or blind (``BlindGate``), from the
whole recording's own signal: its free decays (Prego et al. 2015) and its level over the floor,
against a null of recordings (the bank's training takes, or a dry voice's), none unless they lie
beyond it. Pure numeric kernels apart from the dataclasses; opt-in
(``nsa.live.replay.synthesize_event(..., compensation=)``).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from python_speech_features.base import lifter
from scipy.fft import dct, idct

from nsa.errors import InputError
from nsa.features import MfccConfig, NoiseFloor
from nsa.hmm import gauss, viterbi
from nsa.hmm.avhmm import AVHMM
from nsa.hmm.synth import SynthOptions, reduction, take_neighbours, window_frames
from nsa.io.arrayfile import array_sha256, held_array_sha256

QUIET_SHARE = 0.1  # the clip's quietest tenth of frames give its noise spectrum


@dataclass(frozen=True)
class Condition:
    """A room of ``rt60`` seconds (0: none) and a noise of ``noise_db`` dB over the training
    frames' floor (None: none)."""

    rt60: float = 0.0
    noise_db: float | None = None

    @property
    def clean(self) -> bool:
        return self.rt60 == 0 and self.noise_db is None

    @property
    def n_params(self) -> int:
        return int(self.rt60 > 0) + int(self.noise_db is not None)

    def to_dict(self) -> dict[str, Any]:
        return {"rt60_s": self.rt60, "noise_db": self.noise_db}


@dataclass(frozen=True)
class Compensation:
    """The grid the condition is chosen from per event: every room of ``rt60_grid`` (s) and none,
    times every noise level of ``noise_grid_db`` (dB over the training floor) and none."""

    rt60_grid: tuple[float, ...] = (0.3, 0.5, 0.8)
    noise_grid_db: tuple[float, ...] = ()
    #: "" chooses on the grids above; "fixed" takes the recording's blind estimate (``BlindGate``)
    #: as it is; "neighbourhood" lets the exemplar likelihood choose near it (``NEIGHBOURHOOD``)
    blind: str = ""
    #: the blind gate's null: the bank's own training takes ("training") or a dry voice's ("dry":
    #: the default corpus without its channel model, ``nsa.live.replay.dry_voice_takes``)
    null: str = "training"

    def __post_init__(self) -> None:
        for name, grid in (("rt60_grid", self.rt60_grid), ("noise_grid_db", self.noise_grid_db)):
            if not isinstance(grid, tuple) or not all(isinstance(v, (int, float)) and math.isfinite(v)
                                                      for v in grid):
                raise InputError(f"expected a tuple of finite numbers, got {grid!r}", field=name)
        if any(v <= 0 for v in self.rt60_grid):
            raise InputError(f"expected RT60 values > 0 s (none is always a candidate), got "
                             f"{self.rt60_grid}", field="rt60_grid")
        if self.blind not in ("", "fixed", "neighbourhood"):
            raise InputError(f"expected blind '', 'fixed' or 'neighbourhood', got {self.blind!r}", field="blind")
        if self.null not in ("training", "dry"):
            raise InputError(f"expected null 'training' or 'dry', got {self.null!r}", field="null")
        if not self.rt60_grid and not self.noise_grid_db and not self.blind:
            raise InputError("expected at least one room or noise level to compensate for",
                             field="compensation")

    def conditions(self) -> list[Condition]:
        """Every candidate, no compensation first."""
        rooms = (0.0, *self.rt60_grid)
        noises: tuple[float | None, ...] = (None, *self.noise_grid_db)
        return [Condition(float(r), None if n is None else float(n)) for r, n in itertools.product(rooms, noises)]

    @classmethod
    def grids(cls) -> dict[str, Compensation]:
        """The named kinds: rooms of 0.3 / 0.5 / 0.8 s, noise at 0 / 10 / 20 / 30 dB, or both,
        chosen per event by likelihood; or the recording's blind room and noise (``BlindGate``),
        as estimated or with the likelihood choosing in their neighbourhood, against the bank's
        training takes or ("-dry") a dry voice."""
        noise = (0.0, 10.0, 20.0, 30.0)
        return {"reverb": cls(), "reverb+noise": cls(noise_grid_db=noise),
                "noise": cls(rt60_grid=(), noise_grid_db=noise),
                "blind": cls(rt60_grid=(), blind="fixed"), "blind+nn": cls(rt60_grid=(), blind="neighbourhood"),
                "blind-dry": cls(rt60_grid=(), blind="fixed", null="dry"),
                "blind-dry+nn": cls(rt60_grid=(), blind="neighbourhood", null="dry")}

    @classmethod
    def parse(cls, text: str) -> Compensation:
        """One of ``grids`` by name (``nsa replay/synth --compensate``, the bench)."""
        grids = cls.grids()
        if text not in grids:
            raise InputError(f"unknown compensation {text!r}; expected one of {', '.join(grids)}",
                             field="compensation")
        return grids[text]


# -- features <-> floor-relative mel power ------------------------------------------------------
def _lifter_gain(cfg: MfccConfig) -> np.ndarray:
    return lifter(np.ones((1, cfg.numcep)), cfg.ceplifter)[0]


def band_powers(A: np.ndarray, cfg: MfccConfig) -> np.ndarray:
    """Features ``(T, numcep)`` -> each mel band's power ``(T, nfilt)`` in units of the tracked
    floor: the frame's power ``exp(column 0)`` shared out by the cepstral envelope."""
    A = np.asarray(A, dtype=np.float64)
    c = np.zeros((len(A), cfg.nfilt))
    c[:, 1:cfg.numcep] = A[:, 1:] / _lifter_gain(cfg)[1:]
    shape = np.exp(idct(c, type=2, axis=1, norm="ortho"))
    return np.exp(A[:, :1]) * shape / shape.sum(axis=1, keepdims=True)


def _log_energy_and_cepstra(P: np.ndarray, cfg: MfccConfig) -> tuple[np.ndarray, np.ndarray]:
    logp = np.log(np.maximum(P, 1e-300))
    cep = lifter(dct(logp, type=2, axis=1, norm="ortho")[:, :cfg.numcep], cfg.ceplifter)[:, 1:]
    return np.log(np.maximum(P.sum(axis=1), 1e-300)), cep


def _floor_relative(log_e: np.ndarray, fps: float, cfg: MfccConfig) -> np.ndarray:
    """Column 0 as the front end computes it: over the causally tracked minimum (one take)."""
    floor = NoiseFloor(fps, -np.inf, cfg.floor_window_s).push(log_e)
    return log_e - floor


def reverberate(P: np.ndarray, rt60: float, fps: float) -> np.ndarray:
    """One take's band powers ``(T, B)`` in a room of ``rt60`` s: ``sum_k a^k P_{t-k}``."""
    a = math.exp(-6.0 * math.log(10.0) / (fps * rt60))
    out = np.empty_like(P)
    acc = np.zeros(P.shape[1])
    for t, p in enumerate(P):  # a first-order recursion per band; few bands, few frames
        acc = p + a * acc
        out[t] = acc
    return out


def noise_spectrum(A: np.ndarray, cfg: MfccConfig) -> np.ndarray:
    """The clip's noise spectrum, unit total power ``(nfilt,)``: the mean band shares of its
    quietest ``QUIET_SHARE`` of frames (its floor), flat for an empty clip."""
    if len(A) == 0:
        return np.full(cfg.nfilt, 1.0 / cfg.nfilt)
    A = np.asarray(A, dtype=np.float64)
    k = max(1, int(round(QUIET_SHARE * len(A))))
    quiet = A[np.argsort(A[:, 0], kind="stable")[:k]]
    P = band_powers(quiet, cfg)
    shares = (P / P.sum(axis=1, keepdims=True)).mean(axis=0)
    return shares / shares.sum()


def compensate_audio(A: np.ndarray, lengths: Sequence[int] | np.ndarray, condition: Condition, cfg: MfccConfig,
                     fps: float, noise: np.ndarray | None = None) -> np.ndarray:
    """Training frames ``A`` (takes of ``lengths``) as they would sound in ``condition``: the
    stored features plus the change the condition makes to their reconstruction (module
    docstring); ``A`` itself for no condition. ``noise``: the noise spectrum (``noise_spectrum``),
    needed with a noise level."""
    A = np.asarray(A, dtype=np.float64)
    if condition.clean:
        return A
    if condition.noise_db is not None and noise is None:
        raise InputError("a noise level needs the clip's noise spectrum", field="noise")
    out = A.copy()
    start = 0
    for n in np.asarray(lengths, dtype=np.int64):
        sl = slice(start, start + int(n))
        start += int(n)
        P = band_powers(A[sl], cfg)
        Q = reverberate(P, condition.rt60, fps) if condition.rt60 > 0 else P
        if condition.noise_db is not None:
            Q = Q + 10.0 ** (condition.noise_db / 10.0) * np.asarray(noise)[None, :]
        e0, c0 = _log_energy_and_cepstra(P, cfg)
        e1, c1 = _log_energy_and_cepstra(Q, cfg)
        d_energy = _floor_relative(e1, fps, cfg) - _floor_relative(e0, fps, cfg)
        out[sl, 0] = np.maximum(A[sl, 0] + d_energy, 0.0)
        out[sl, 1:] = A[sl, 1:] + (c1 - c0)
    return out


def _state_gaussians(model: AVHMM, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each state's audio mean and covariance over its training frames' audio ``A`` (the state
    labels), floored as training floors them (``audio_min_covar`` of each feature's variance)."""
    D = A.shape[1]
    means, covars = np.empty((model.n_states, D)), np.empty((model.n_states, D, D))
    for k in range(model.n_states):
        X = A[model.partition(k)]
        means[k] = X.mean(0)
        covars[k] = np.cov(X, rowvar=False, bias=True).reshape(D, D) if len(X) > 1 else np.zeros((D, D))
    floor = model.audio_min_covar * np.maximum(A.var(0), 1e-12)
    covars[:, np.arange(D), np.arange(D)] += floor
    return means, gauss.floor_eigenvalues(covars, float(floor.min()))


def _with_audio(model: AVHMM, A: np.ndarray, means: np.ndarray, covars: np.ndarray) -> AVHMM:
    out = copy.copy(model)  # the visual side and the passenger streams are shared, not copied
    out.__dict__.pop("_audio_chols", None)
    out.train_audio_, out.audio_means_, out.audio_covars_ = A, means, covars
    return out


def compensate_model(model: AVHMM, condition: Condition, cfg: MfccConfig, fps: float,
                     noise: np.ndarray | None = None) -> AVHMM:
    """A copy of ``model`` whose training frames' audio is in ``condition`` and whose audio
    Gaussians moved with them (single-pass retraining on the state labels: each state's mean by
    the change of its frames' mean, its covariance widened by the growth of theirs, never
    narrowed, so that it stays positive definite); the visual side is the model's own. ``model``
    itself for no condition."""
    if condition.clean:
        return model
    A0 = model.train_audio_
    A1 = compensate_audio(A0, model.lengths_, condition, cfg, fps, noise)
    m0, c0 = _state_gaussians(model, A0)
    m1, c1 = _state_gaussians(model, A1)
    w, U = np.linalg.eigh(c1 - c0)
    grow = np.einsum("kij,kj,klj->kil", U, np.maximum(w, 0.0), U)
    return _with_audio(model, A1, model.audio_means_ + (m1 - m0), model.audio_covars_ + grow)


class _MatchSpace:
    """avhmm+'s audio match space of ``model`` (``nsa.hmm.synth.Synthesizer``: z-scored by the
    uncompensated training audio, ``context`` frames either side, ``context_dims`` leading
    directions): fixed units in which every condition's exemplars are compared."""

    def __init__(self, model: AVHMM, options: SynthOptions):
        A = model.train_audio_
        self.mu, self.sd = A.mean(0), np.maximum(A.std(0), 1e-9)
        self.w = options.context
        self.lengths = model.lengths_
        flat = self._flat(((A - self.mu) / self.sd)[take_neighbours(self.lengths, self.w)])
        self.reduce = reduction(flat, options.context_dims, options.context_whiten) if options.context_dims else None

    def _flat(self, W: np.ndarray) -> np.ndarray:
        return W.reshape(len(W), -1) / math.sqrt(W.shape[1])

    def _project(self, flat: np.ndarray) -> np.ndarray:
        return flat if self.reduce is None else (flat - self.reduce[0]) @ self.reduce[1]

    def exemplars(self, A_train: np.ndarray) -> np.ndarray:
        return self._project(self._flat(((A_train - self.mu) / self.sd)[take_neighbours(self.lengths, self.w)]))

    def clip(self, A: np.ndarray) -> np.ndarray:
        return self._project(self._flat(window_frames((A - self.mu) / self.sd, self.w)))


def exemplar_loglik(clip: np.ndarray, exemplars: np.ndarray) -> float:
    """The clip's log-likelihood (up to a constant) under the nearest-neighbour density of the
    exemplars (Loftsgaarden & Quesenberry 1965): ``-(d/2) sum_t log r_t^2``, ``r_t`` the distance
    from frame ``t`` to its nearest exemplar, ``d`` the space's dimension."""
    rows = max(1, (1 << 22) // max(1, len(exemplars)))
    nearest = np.concatenate([viterbi.sq_dists(clip[i:i + rows], exemplars).min(1)
                              for i in range(0, len(clip), rows)]) if len(clip) else np.zeros(0)
    return float(-0.5 * clip.shape[1] * np.log(nearest + 1e-6).sum())


def _best_of(model: AVHMM, A: np.ndarray, candidates: Sequence[Condition], cfg: MfccConfig, fps: float,
             options: SynthOptions, noise: np.ndarray | None, penalise: bool) -> tuple[Condition, list[dict[str, Any]]]:
    """The candidate whose compensated exemplars explain ``A`` best (``exemplar_loglik``), with
    the BIC penalty ``0.5 k ln T`` if ``penalise``; and each candidate's row."""
    T = len(A)
    space = _MatchSpace(model, options)
    clip = space.clip(A) if T else np.zeros((0, 1))
    rows = []
    best: tuple[float, Condition] | None = None
    for cond in candidates:
        A1 = compensate_audio(model.train_audio_, model.lengths_, cond, cfg, fps, noise)
        ll = exemplar_loglik(clip, space.exemplars(A1)) if T else 0.0
        penalty = 0.5 * cond.n_params * math.log(max(T, 1)) if penalise else 0.0
        rows.append({**cond.to_dict(), "loglik_per_frame": ll / max(T, 1), "penalty": penalty})
        if best is None or ll - penalty > best[0]:
            best = (ll - penalty, cond)
    assert best is not None
    return best[1], rows


def choose_condition(model: AVHMM, A: np.ndarray, compensation: Compensation, cfg: MfccConfig,
                     fps: float, options: SynthOptions, gate: BlindGate | None = None,
                     recording: np.ndarray | None = None) -> tuple[Condition, np.ndarray | None, dict[str, Any]]:
    """The condition of ``compensation``'s grid under which ``model``'s compensated training
    frames explain the event ``A`` best, in the space avhmm+ matches in (``options``): the
    nearest-neighbour log-likelihood (``exemplar_loglik``) with a BIC penalty of ``0.5 k ln T``
    (module docstring). A blind ``compensation`` takes ``gate``'s condition of the whole
    ``recording`` (default: the event) instead, as it is ("fixed") or the likelihood's choice in
    its neighbourhood ("neighbourhood": none is then no candidate). Returns the condition, the
    noise spectrum it was compensated with (None without noise), and what was compared: each
    candidate's log-likelihood per frame and penalty (and the blind estimates)."""
    A = model.check_audio(A)
    if compensation.blind:
        if gate is None:
            raise InputError("a blind compensation needs the bank's gate (BlindGate.of_models)", field="gate")
        rec = A if recording is None else model.check_audio(recording)
        cond, est = gate.condition(rec, cfg, fps)
        noise = noise_spectrum(rec, cfg) if cond.noise_db is not None else None
        info: dict[str, Any] = {"blind": est}
        if compensation.blind == "neighbourhood" and not cond.clean:
            cond, info["candidates"] = _best_of(model, A, neighbourhood(cond), cfg, fps, options, noise, False)
        info["condition"] = cond.to_dict()
        return cond, noise, info
    noise = noise_spectrum(A, cfg) if compensation.noise_grid_db else None
    best, rows = _best_of(model, A, compensation.conditions(), cfg, fps, options, noise, True)
    return best, noise, {"condition": best.to_dict(), "candidates": rows}


# -- the recording's room and noise, estimated blind --------------------------------------------
# A free-decay region (Prego, de Lima, Zambrano-Lopez & Lee, WASPAA 2015; the sub-band method of
# the ACE challenge, Eaton et al. 2016): a run of frames over which a mel band's power falls every
# frame, cut to the part above the band's floor, long and deep enough for a slope. A room bounds
# how fast a band can decay (Ratnam et al. 2003), so the median decay over a whole recording
# measures the room; the voice's own offsets make a dry take's estimate > 0.
FDR_MIN_FRAMES = 6
FDR_MIN_RANGE_DB = 10.0
FDR_FLOOR_PERCENTILE = 10.0
FDR_FLOOR_MARGIN_DB = 5.0
SNR_PERCENTILE = 95.0  # the recording's level: this percentile of the floor-relative energy
NULL_ROOM_QUANTILE = 0.95  # a room only if the decays are slower than 95 % of the training takes'
NULL_SNR_QUANTILE = 0.05  # a noise only if louder than in 95 % of the training takes
CALIBRATION_RT60 = (0.2, 0.3, 0.5, 0.8, 1.2)  # rooms the training takes are put in to map estimates
NEIGHBOURHOOD = ((0.75, 1.0, 4.0 / 3.0), (-5.0, 0.0, 5.0))  # RT60 factors, noise dB steps
_DB = 10.0 / math.log(10.0)


def free_decay_rt60s(A: np.ndarray, cfg: MfccConfig, fps: float) -> np.ndarray:
    """Each free-decay region's RT60 (s): ``-60 / slope``, the slope (dB/s) by least squares."""
    L = 10.0 * np.log10(np.maximum(band_powers(A, cfg), 1e-300))
    out = []
    for x in L.T:
        above = x > np.percentile(x, FDR_FLOOR_PERCENTILE) + FDR_FLOOR_MARGIN_DB
        falls = np.diff(x) < 0
        t, n = 0, len(falls)
        while t < n:
            if not falls[t]:
                t += 1
                continue
            s = t
            while t < n and falls[t]:
                t += 1
            seg = x[s:t + 1][above[s:t + 1]]  # a falling run: above the floor is a prefix of it
            if len(seg) >= FDR_MIN_FRAMES and seg[0] - seg[-1] >= FDR_MIN_RANGE_DB:
                slope = np.polyfit(np.arange(len(seg)) / fps, seg, 1)[0]
                if slope < 0:
                    out.append(-60.0 / slope)
    return np.asarray(out, dtype=np.float64)


def blind_rt60(A: np.ndarray, cfg: MfccConfig, fps: float) -> float:
    """The recording's RT60 estimate (s): the median over its free-decay regions; NaN without."""
    v = free_decay_rt60s(A, cfg, fps)
    return float(np.median(v)) if len(v) else float("nan")


def snr_db(A: np.ndarray) -> float:
    """The recording's level over its tracked floor (dB): ``SNR_PERCENTILE`` of column 0."""
    return float(_DB * np.percentile(np.asarray(A)[:, 0], SNR_PERCENTILE)) if len(A) else float("nan")


@dataclass(frozen=True)
class BlindGate:
    """A recording's room and noise from its own signal, against the null of the bank's training
    takes (``of_models``): a room of ``rt60_map(estimate)`` s only if its blind RT60 exceeds
    ``room_limit_s``; a noise only if its SNR is under ``snr_limit_db``, at the level that brings
    the median training take (``snr_median_db``) to the recording's SNR."""

    room_limit_s: float
    snr_limit_db: float
    snr_median_db: float
    calibration: tuple[tuple[float, float], ...]  # (room added, median estimate), 0 first

    @classmethod
    def of_models(cls, models: Sequence[AVHMM], cfg: MfccConfig, fps: float,
                  null: Sequence[np.ndarray] | None = None) -> BlindGate:
        """The null and the calibration from every training take of ``models``: each take
        as it is (one take = one recording), then put in each of ``CALIBRATION_RT60``'s rooms by
        the compensation's own room model. ``null``: other recordings' features to take the
        limits from (the levels stay the training takes': the compensation acts on them)."""
        takes = []
        for m in models:
            bounds = np.cumsum([0, *np.asarray(m.lengths_, dtype=np.int64)])
            takes += [m.train_audio_[a:b] for a, b in zip(bounds[:-1], bounds[1:])]
        if not takes or (null is not None and not len(null)):
            raise InputError("expected models with training takes and a non-empty null", field="models")
        est0 = np.array([blind_rt60(a, cfg, fps) for a in takes])
        snr = np.array([snr_db(a) for a in takes])
        calib = [(0.0, float(np.nanmedian(est0)))]
        for r in CALIBRATION_RT60:
            est = [blind_rt60(compensate_audio(a, [len(a)], Condition(r), cfg, fps), cfg, fps) for a in takes]
            calib.append((r, float(np.nanmedian(est))))
        est_null = est0 if null is None else np.array([blind_rt60(a, cfg, fps) for a in null])
        snr_null = snr if null is None else np.array([snr_db(a) for a in null])
        return cls(float(np.nanquantile(est_null, NULL_ROOM_QUANTILE)),
                   float(np.nanquantile(snr_null, NULL_SNR_QUANTILE)), float(np.nanmedian(snr)), tuple(calib))

    def rt60_map(self, estimate: float) -> float:
        """The room to add for a blind estimate: the calibration inverted (piecewise linear)."""
        est = [e for _, e in self.calibration]
        rooms = [r for r, _ in self.calibration]
        order = np.argsort(est)
        return float(np.clip(np.interp(estimate, np.asarray(est)[order], np.asarray(rooms)[order]),
                             0.1, max(CALIBRATION_RT60)))

    def condition(self, A: np.ndarray, cfg: MfccConfig, fps: float) -> tuple[Condition, dict[str, Any]]:
        """The recording ``A``'s condition and its estimates."""
        est, snr = blind_rt60(A, cfg, fps), snr_db(A)
        room = self.rt60_map(est) if est > self.room_limit_s else 0.0
        noise = None
        if snr < self.snr_limit_db:
            noise = _DB * math.log(max(10.0 ** ((self.snr_median_db - snr) / 10.0) - 1.0, 1e-3))
        return Condition(room, noise), {"rt60_s": est if math.isfinite(est) else None,
                                        "snr_db": snr if math.isfinite(snr) else None}


def neighbourhood(cond: Condition) -> list[Condition]:
    """``cond``'s present components times ``NEIGHBOURHOOD``'s factors / steps (noise >= 0 dB)."""
    rooms = [cond.rt60 * f for f in NEIGHBOURHOOD[0]] if cond.rt60 > 0 else [0.0]
    noises: list[float | None] = ([max(0.0, cond.noise_db + d) for d in NEIGHBOURHOOD[1]]
                                  if cond.noise_db is not None else [None])
    return [Condition(r, n) for r, n in dict.fromkeys(itertools.product(rooms, noises))]


_GATES: dict[str, BlindGate] = {}


def blind_gate(models: Sequence[AVHMM], cfg: MfccConfig, fps: float,
               null: Sequence[np.ndarray] | None = None) -> BlindGate:
    """``BlindGate.of_models``, once per process for the same training takes and null."""
    h = hashlib.sha256(f"{cfg} {fps}".encode())
    for m in models:  # the training takes hashed once per array (replay asks once per event)
        lengths = array_sha256(np.asarray(m.lengths_, dtype=np.int64))
        h.update(f"{held_array_sha256(m.train_audio_)}:{lengths};".encode())
    for a in null or ():
        h.update(b"null" + np.ascontiguousarray(a).tobytes())
    key = h.hexdigest()
    if key not in _GATES:
        _GATES[key] = BlindGate.of_models(models, cfg, fps, null)
    return _GATES[key]
