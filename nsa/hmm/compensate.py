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

The condition is chosen per event by maximum likelihood over a small grid (``Compensation``):
the event's forward log-likelihood under the compensated audio HMM of its top model, with a BIC
penalty of ``0.5 k ln T`` nats against no compensation (``k`` the condition's non-zero
parameters, ``T`` the event's frames; Schwarz 1978). Pure numeric kernels apart from the two
dataclasses; opt-in (``nsa.live.replay.synthesize_event(..., compensation=)``).
"""

from __future__ import annotations

import copy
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

    def __post_init__(self) -> None:
        for name, grid in (("rt60_grid", self.rt60_grid), ("noise_grid_db", self.noise_grid_db)):
            if not isinstance(grid, tuple) or not all(isinstance(v, (int, float)) and math.isfinite(v)
                                                      for v in grid):
                raise InputError(f"expected a tuple of finite numbers, got {grid!r}", field=name)
        if any(v <= 0 for v in self.rt60_grid):
            raise InputError(f"expected RT60 values > 0 s (none is always a candidate), got "
                             f"{self.rt60_grid}", field="rt60_grid")
        if not self.rt60_grid and not self.noise_grid_db:
            raise InputError("expected at least one room or noise level to compensate for",
                             field="compensation")

    def conditions(self) -> list[Condition]:
        """Every candidate, no compensation first."""
        rooms = (0.0, *self.rt60_grid)
        noises: tuple[float | None, ...] = (None, *self.noise_grid_db)
        return [Condition(float(r), None if n is None else float(n)) for r, n in itertools.product(rooms, noises)]

    @classmethod
    def grids(cls) -> dict[str, Compensation]:
        """The named grids: rooms of 0.3 / 0.5 / 0.8 s, noise at 0 / 10 / 20 / 30 dB, or both."""
        noise = (0.0, 10.0, 20.0, 30.0)
        return {"reverb": cls(), "reverb+noise": cls(noise_grid_db=noise),
                "noise": cls(rt60_grid=(), noise_grid_db=noise)}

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


def choose_condition(model: AVHMM, A: np.ndarray, compensation: Compensation, cfg: MfccConfig,
                     fps: float, options: SynthOptions) -> tuple[Condition, np.ndarray | None, dict[str, Any]]:
    """The condition of ``compensation``'s grid under which ``model``'s compensated training
    frames explain the event ``A`` best, in the space avhmm+ matches in (``options``): the
    nearest-neighbour log-likelihood (``exemplar_loglik``) with a BIC penalty of ``0.5 k ln T``
    (module docstring). Returns it, the noise spectrum it was compensated with (None without a
    noise grid), and what was compared: each candidate's log-likelihood per frame and penalty."""
    A = model.check_audio(A)
    T = len(A)
    noise = noise_spectrum(A, cfg) if compensation.noise_grid_db else None
    space = _MatchSpace(model, options)
    clip = space.clip(A) if T else np.zeros((0, 1))
    rows = []
    best: tuple[float, Condition] | None = None
    for cond in compensation.conditions():
        A1 = compensate_audio(model.train_audio_, model.lengths_, cond, cfg, fps, noise)
        ll = exemplar_loglik(clip, space.exemplars(A1)) if T else 0.0
        penalty = 0.5 * cond.n_params * math.log(max(T, 1))
        rows.append({**cond.to_dict(), "loglik_per_frame": ll / max(T, 1), "penalty": penalty})
        if best is None or ll - penalty > best[0]:
            best = (ll - penalty, cond)
    assert best is not None
    return best[1], noise, {"condition": best[1].to_dict(), "candidates": rows}
