"""Two-level Viterbi synthesis from audio alone (PAPER_NOTES steps 8–9), offline and fixed-lag.

High level: the audio HMM's Viterbi path gives a state per frame. Low level: at frame t the
candidates are the training frames of state sₜ's partition; a candidate's cost is the squared
Mahalanobis distance between the new audio vector and the candidate's paired training audio,
under state sₜ's audio covariance; a transition between consecutive candidates costs ``weight``
times the squared Mahalanobis distance between their visual vectors, under the pooled covariance
of all training visual vectors. Both are whitened once (``nsa.hmm.gauss``), so the search is a
Euclidean one on arrays. The paper's "probabilities" are read as these costs (negative
log-likelihoods up to scale), hence ``weight = 1`` for the paper's method.

``SynthOptions`` holds the variants: ``beam`` keeps only the best candidates by audio cost at each
frame (exact when ``None``); ``context`` adds a causal audio delta ``aₜ − aₜ₋c`` to the costs;
``smooth`` averages the output path over ±``smooth`` frames. ``PAPER`` is the paper's method
(``avhmm``); ``plus_options()`` reads the measured improvement (``avhmm+``) from config/model.toml.
"""

from __future__ import annotations

import collections
import logging
import tomllib
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from nsa.errors import InputError
from nsa.hmm import gauss, viterbi
from nsa.hmm.avhmm import AVHMM
from nsa.paths import CONFIG_DIR

log = logging.getLogger(__name__)

MODEL_CONFIG = CONFIG_DIR / "model.toml"


@dataclass(frozen=True)
class SynthOptions:
    """How the low-level search weighs and prunes; the defaults are the paper's method."""

    weight: float = 1.0
    beam: int | None = None
    context: int = 0
    smooth: int = 0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.weight) and self.weight >= 0):
            raise InputError(f"expected a finite weight >= 0, got {self.weight!r}", field="weight")
        for name in ("context", "smooth"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise InputError(f"expected an integer >= 0, got {v!r}", field=name)
        if self.beam is not None and (not isinstance(self.beam, int) or self.beam < 1):
            raise InputError(f"expected a positive integer or none, got {self.beam!r}", field="beam")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "options") -> SynthOptions:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise InputError(f"unknown keys {unknown}; expected some of {sorted(known)}", field=source)
        d = dict(d)
        if d.get("beam") == 0:
            d["beam"] = None  # TOML has no null: 0 means "no beam" there
        return cls(**d)


PAPER = SynthOptions()


def load_model_config(path: str | Path = MODEL_CONFIG) -> dict[str, Any]:
    """config/model.toml as a dict (an InputError names the file if it does not parse)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"not valid TOML: {e}", path=path) from e


def plus_options(path: str | Path = MODEL_CONFIG) -> SynthOptions:
    """The ``avhmm+`` options from ``[synth.plus]`` of config/model.toml."""
    cfg = load_model_config(path).get("synth", {}).get("plus")
    if cfg is None:
        raise InputError("missing section [synth.plus]", path=path)
    return SynthOptions.from_dict(cfg, source="[synth.plus]")


def context_features(A: np.ndarray, context: int) -> np.ndarray:
    """``[aₜ, aₜ − aₜ₋c]`` per frame (causal, so online and offline agree); ``A`` itself if c = 0."""
    if context == 0:
        return A
    past = np.concatenate([np.repeat(A[:1], min(context, len(A)), axis=0), A[:-context]])[:len(A)]
    return np.hstack([A, A - past])


def smoothing_weights(radius: int) -> np.ndarray:
    """Gaussian weights over ``-radius..radius`` (σ = radius / 2), not yet normalised."""
    if radius == 0:
        return np.ones(1)
    x = np.arange(-radius, radius + 1, dtype=float)
    return np.exp(-0.5 * (x / (radius / 2.0)) ** 2)


def _smooth_frame(V: np.ndarray, j: int, w: np.ndarray, radius: int) -> np.ndarray:
    lo, hi = max(0, j - radius), min(len(V), j + radius + 1)
    ww = w[lo - j + radius:hi - j + radius]
    return ww @ V[lo:hi] / ww.sum()


def smooth_path(V: np.ndarray, radius: int) -> np.ndarray:
    """Weighted moving average over ±radius frames, renormalised where the clip ends."""
    if radius == 0 or len(V) == 0:
        return V
    w = smoothing_weights(radius)
    return np.stack([_smooth_frame(V, j, w, radius) for j in range(len(V))])


class Synthesizer:
    """Audio features ``(T, D)`` → PCA parameters ``(T, d)`` → markers ``(T, 30, 3)`` mm.

    ``preprocessor`` is the one the model's visual parameters came from (its ``inverse`` maps
    parameters back to markers); it may be None when only ``synthesize_params`` is used.
    """

    def __init__(self, model: AVHMM, preprocessor: Any = None, options: SynthOptions | None = None):
        model._fitted()
        self.model = model
        self.preprocessor = preprocessor
        self.options = options or PAPER
        self._prepare()

    def _prepare(self) -> None:
        m, o = self.model, self.options
        V, A = m.train_visual_, m.train_audio_
        starts = np.concatenate([[0], np.cumsum(m.lengths_)[:-1]])
        F = np.concatenate([context_features(A[s:s + n], o.context)
                            for s, n in zip(starts, m.lengths_)])
        v_cov = np.atleast_2d(np.cov(V, rowvar=False, bias=True))
        v_cov[np.diag_indices_from(v_cov)] += m.min_covar
        self._visual_white = gauss.whiten(V, gauss.cholesky(v_cov[None])[0])
        self._idx, self._audio_white, self._chols = [], [], []
        a_floor = m.audio_min_covar * np.maximum(F.var(0), 1e-12)
        for k in range(m.n_states):
            idx = m.partition(k)
            if o.context == 0:
                chol = m.audio_chols()[k]
            else:
                # The remap gives Gaussians over the raw features only; the delta part of the
                # cost uses the covariance of the partition's own context features.
                Fk = F[idx]
                cov = np.atleast_2d(np.cov(Fk, rowvar=False, bias=True)) if len(idx) > 1 \
                    else np.zeros((F.shape[1], F.shape[1]))
                cov[np.diag_indices_from(cov)] += a_floor
                chol = gauss.cholesky(cov[None])[0]
            self._idx.append(idx)
            self._chols.append(chol)
            self._audio_white.append(gauss.whiten(F[idx], chol))
        self._weights = smoothing_weights(o.smooth)

    # -- the two levels ------------------------------------------------------------------------
    def states(self, A: np.ndarray) -> np.ndarray:
        """High level: the audio HMM's Viterbi state path."""
        return self.model.decode(A)

    def candidates(self, f_t: np.ndarray, state: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Training frame indices, audio costs and whitened visual vectors of one frame's candidates."""
        w = gauss.whiten(f_t[None], self._chols[state])[0]
        cost = ((self._audio_white[state] - w) ** 2).sum(1)
        idx = self._idx[state]
        beam = self.options.beam
        if beam is not None and len(cost) > beam:
            keep = np.argpartition(cost, beam - 1)[:beam]
            idx, cost = idx[keep], cost[keep]
        return idx, cost, self._visual_white[idx]

    def low_level(self, F: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Low level: the training frame chosen at each frame, ``(T,)`` indices."""
        cands = [self.candidates(F[t], int(s)) for t, s in enumerate(states)]
        _, path = viterbi.candidate_viterbi([c[1] for c in cands], [c[2] for c in cands],
                                            self.options.weight)
        return np.array([c[0][i] for c, i in zip(cands, path)], dtype=np.intp)

    def _warn_input(self, A: np.ndarray) -> None:
        if len(A) == 0:
            log.warning("empty clip: synthesising 0 frames")
            return
        lf = self.model.audio_log_frameprob(A)
        # Frames farther than every state's audio Gaussian reaches (chi² 0.9999 quantile).
        from scipy.stats import chi2

        limit = chi2.ppf(0.9999, A.shape[1])
        D = A.shape[1]
        maha = -2.0 * lf.max(1) - D * np.log(2 * np.pi)
        log_det_max = 2.0 * np.log(np.abs(np.diagonal(self.model.audio_chols(), axis1=1,
                                                       axis2=2))).sum(1).max()
        far = np.mean(maha - log_det_max > limit)
        if far > 0.5:
            log.warning("%.0f%% of the clip's frames lie far outside the model's training audio; "
                        "the output is the nearest training motion, not a confident match",
                        100 * far)

    def synthesize_params(self, A: np.ndarray) -> np.ndarray:
        """PCA parameters ``(T, d)`` synthesised from audio features ``(T, D)``."""
        A = self.model.check_audio(A)
        self._warn_input(A)
        if len(A) == 0:
            return np.empty((0, self.model.n_visual_features_))
        frames = self.low_level(context_features(A, self.options.context), self.states(A))
        return smooth_path(self.model.train_visual_[frames], self.options.smooth)

    def state_means(self, A: np.ndarray) -> np.ndarray:
        """The paper's named inferior baseline: each frame rendered as its state's visual mean."""
        return self.model.means_[self.states(A)]

    def to_markers(self, V: np.ndarray) -> np.ndarray:
        if self.preprocessor is None:
            raise InputError("no preprocessor given: cannot map parameters to markers",
                             field="preprocessor")
        if len(V) == 0:
            return np.empty((0, 30, 3))
        return np.asarray(self.preprocessor.inverse(V))

    def synthesize(self, A: np.ndarray) -> np.ndarray:
        """Markers ``(T, 30, 3)`` in mm (the preprocessor's reference identity, head frame)."""
        return self.to_markers(self.synthesize_params(A))


class FixedLagSynthesizer:
    """Online two-level synthesis: ``push(aₜ)`` returns the markers of frame ``t − lag``.

    The lag is split between the high-level Viterbi (decides the state of frame t − L₁ from the
    best partial path), the low-level one (decides the candidate L₂ frames after that) and the
    output smoothing (radius r ≤ lag). Each level runs the offline kernels' own ``*_step``, so a
    lag longer than the clip gives exactly the offline result once ``flush()`` is called.
    """

    def __init__(self, model: AVHMM, preprocessor: Any = None, lag: int = 12,
                 options: SynthOptions | None = None):
        if not isinstance(lag, (int, np.integer)) or lag < 0:
            raise InputError(f"expected an integer >= 0, got {lag!r}", field="lag")
        self.core = Synthesizer(model, preprocessor, options)
        self.lag = int(lag)
        self.radius = min(self.core.options.smooth, self.lag)
        self.lag_high = (self.lag - self.radius) // 2
        self.lag_low = self.lag - self.radius - self.lag_high
        self._log_start, self._log_trans = model.log_params()
        self.reset()

    def reset(self) -> None:
        """Forget the clip so far (a new utterance starts)."""
        self._n = 0
        self._delta: np.ndarray | None = None
        self._hbacks: collections.deque = collections.deque(maxlen=max(self.lag_high, 1))
        self._hist: collections.deque = collections.deque(maxlen=max(self.core.options.context, 1))
        self._pending: collections.deque = collections.deque()  # features awaiting a state
        self._m = 0  # frames handed to the low level
        self._acc: np.ndarray | None = None
        self._prev_vis: np.ndarray | None = None
        self._lcands: collections.deque = collections.deque()  # (frame idx, backpointer)
        self._committed: list[np.ndarray] = []
        self._emitted = 0

    # -- high level ----------------------------------------------------------------------------
    def _features(self, a: np.ndarray) -> np.ndarray:
        c = self.core.options.context
        if c == 0:
            return a
        past = self._hist[0] if self._hist else a  # aₜ₋c, or a₀ before c frames have passed
        self._hist.append(a)
        return np.concatenate([a, a - past])

    def _push_high(self, a: np.ndarray) -> None:
        m = self.core.model
        lf = gauss.log_gaussian(a[None], m.audio_means_, m.audio_chols())[0]
        if self._delta is None:
            self._delta = self._log_start + lf
        else:
            self._delta, back = viterbi.viterbi_step(self._delta, self._log_trans, lf)
            self._hbacks.append(back)
        self._pending.append(self._features(a))
        self._n += 1
        if self.lag_high == 0 or self._n > self.lag_high:
            state = int(np.argmax(self._delta))
            for back in reversed(list(self._hbacks)[-self.lag_high:] if self.lag_high else []):
                state = int(back[state])
            self._push_low(self._pending.popleft(), state)

    def _flush_high(self) -> None:
        n = len(self._pending)
        if n == 0:
            return
        backs = list(self._hbacks)[-(n - 1):] if n > 1 else []
        path = viterbi.backtrack(int(np.argmax(self._delta)), backs)
        for s in path:
            self._push_low(self._pending.popleft(), int(s))

    # -- low level -----------------------------------------------------------------------------
    def _push_low(self, f: np.ndarray, state: int) -> None:
        idx, cost, vis = self.core.candidates(f, state)
        if self._acc is None:
            self._acc, back = np.asarray(cost, dtype=float), None
        else:
            self._acc, back = viterbi.candidate_step(self._acc, self._prev_vis, cost, vis,
                                                     self.core.options.weight)
        self._prev_vis = vis
        self._lcands.append((idx, back))
        self._m += 1
        if len(self._lcands) > self.lag_low:
            i = int(np.argmin(self._acc))
            items = list(self._lcands)
            for idx_k, back_k in reversed(items[1:]):
                i = int(back_k[i])
            self._commit(items[0][0][i])
            self._lcands.popleft()

    def _flush_low(self) -> None:
        if not self._lcands:
            return
        items = list(self._lcands)
        i = int(np.argmin(self._acc))
        chosen = [items[-1][0][i]]
        for k in range(len(items) - 1, 0, -1):
            i = int(items[k][1][i])
            chosen.append(items[k - 1][0][i])
        for frame in reversed(chosen):
            self._commit(frame)
        self._lcands.clear()

    # -- smoothing and output ------------------------------------------------------------------
    def _commit(self, frame: int) -> None:
        self._committed.append(self.core.model.train_visual_[frame])

    def _ready(self, final: bool) -> list[np.ndarray]:
        out, r, n = [], self.radius, len(self._committed)
        while self._emitted < n and (final or self._emitted + r < n):
            j = self._emitted
            lo = max(0, j - r)
            window = np.asarray(self._committed[lo:min(n, j + r + 1)])
            out.append(_smooth_frame(window, j - lo, self.core._weights, r) if r else window[j - lo])
            self._emitted += 1
        # Frames older than the smoothing window are no longer needed.
        drop = max(0, self._emitted - r)
        if drop > 0 and final is False and drop > 4 * (r + 1):
            del self._committed[:drop]
            self._emitted -= drop
        return out

    def push_params(self, a_t: np.ndarray) -> np.ndarray | None:
        """Feed one audio frame; return the PCA parameters of frame t − lag once there is one."""
        a = np.asarray(a_t, dtype=float).reshape(-1)
        self.core.model.check_audio(a[None])
        self._push_high(a)
        ready = self._ready(final=False)
        return ready[0] if ready else None

    def push(self, a_t: np.ndarray) -> np.ndarray | None:
        """Feed one audio frame; return the markers ``(30, 3)`` of frame t − lag, or None."""
        v = self.push_params(a_t)
        return None if v is None else self.core.to_markers(v[None])[0]

    def flush_params(self) -> np.ndarray:
        """End of the utterance: the parameters of every frame not yet returned ``(n, d)``."""
        self._flush_high()
        self._flush_low()
        ready = self._ready(final=True)
        d = self.core.model.n_visual_features_
        out = np.asarray(ready).reshape(len(ready), d)
        self.reset()
        return out

    def flush(self) -> np.ndarray:
        """End of the utterance: the markers of every frame not yet returned ``(n, 30, 3)``."""
        return self.core.to_markers(self.flush_params())
