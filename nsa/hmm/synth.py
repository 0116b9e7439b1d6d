"""Two-level Viterbi synthesis from audio alone (PAPER_NOTES steps 8–9), offline and fixed-lag.

High level: the audio HMM's Viterbi path gives a state per frame. Low level: at frame t the
candidates are the training frames of state sₜ's partition; a candidate's cost is the squared
Mahalanobis distance between the new audio vector and the candidate's paired training audio,
under state sₜ's audio covariance; a transition between consecutive candidates costs ``weight``
times the squared Mahalanobis distance between their visual vectors, under the pooled covariance
of all training visual vectors. Both are whitened once (``nsa.hmm.gauss``), so the search is a
Euclidean one on arrays. The paper's "probabilities" are read as these costs (negative
log-likelihoods up to scale), hence ``weight = 1`` for the paper's method (``PAPER``).

``SynthOptions`` holds the variants, chosen by measurement for ``avhmm+`` (``plus_options()``,
config/model.toml ``[synth.plus]``):

- ``context`` w: the audio cost compares the ±w-frame audio neighbourhoods of the clip frame and
  of the candidate (inside its own take), averaged over the 2w+1 offsets;
- ``metric``: ``"state"`` whitens audio by the decoded state's covariance (the paper);
  ``"zscore"`` standardises each MFCC by its training spread (full whitening amplifies the
  low-variance, noisy cepstral directions);
- ``scope``: ``"state"`` searches the decoded state's partition (the paper); ``"all"`` every
  training frame of the model, ranked by audio cost;
- ``beam``: keep only the best candidates by audio cost at each frame (exact when ``None``);
- ``soft`` τ: instead of the single cheapest path, each frame outputs the average of its
  candidates' visual vectors weighted by ``exp(−(M − min M)/τ)``, M being the cost of the cheapest
  whole path through that candidate (min-marginals; τ → 0 is the Viterbi path);
- ``smooth`` r: a Gaussian moving average of the output over ±r frames;
- ``context_dims`` m: the audio cost in the m leading principal directions of the training
  neighbourhoods (0: all of them, the exact cost); ``context_whiten``: each of those directions
  scaled to unit spread (a Mahalanobis cost over the neighbourhoods' own covariance);
- ``state_prior`` λ (scope "all"): a candidate outside the decoded state's partition costs λ more
  (the state path as a prior instead of a filter; measured, it does not help: see
  docs/results/expressive_motion.md);
- ``detail``, ``gv``, ``gv_scale``, ``head``: rendering (``Synthesizer``): the chosen frames' own
  markers, GV compensation to ``gv_scale`` × the training takes' GV, the head motion.

``combine_frames`` is avhmm+'s top-n combination over several models (T3: unknown voices).
"""

from __future__ import annotations

import collections
import copy
import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from nsa.config import MODEL_CONFIG, SYNTH_METHODS, load_model_config
from nsa.errors import InputError
from nsa.hmm import gauss, gv, viterbi
from nsa.hmm.avhmm import AVHMM
from nsa.markers import MARKER_NAMES
from nsa.prep.headpose import apply_head_pose

log = logging.getLogger(__name__)

# One frame's candidates: training-frame indices, audio costs, whitened visual vectors.
Candidates = tuple[np.ndarray, np.ndarray, np.ndarray]



@dataclass(frozen=True)
class SynthOptions:
    """How the low-level search weighs, prunes and renders; the defaults are the paper's method."""

    weight: float = 1.0
    beam: int | None = None
    # The paper's search is exact. A partition of P training frames would cost P² per frame (a
    # capture where one state holds half the frames: ~10¹¹ steps a clip); the low-level step
    # bounds it exactly instead (``viterbi.candidate_step``; docs/results/offline_speed.md). A
    # number keeps only that many candidates, the best by audio cost, and reports the frames cut
    # (``capped_frames``). None: always exact.
    max_candidates: int | None = None
    context: int = 0
    metric: str = "state"
    scope: str = "state"
    soft: float = 0.0
    smooth: int = 0
    detail: bool = False
    gv: bool = False
    gv_scale: float = 1.0
    head: bool = False
    state_prior: float = 0.0
    context_dims: int = 0
    context_whiten: bool = False

    def __post_init__(self) -> None:
        for name in ("detail", "gv", "head", "context_whiten"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"expected true or false, got {getattr(self, name)!r}", field=name)
        for name in ("weight", "soft", "state_prior", "gv_scale"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise InputError(f"expected a finite number >= 0, got {v!r}", field=name)
        for name in ("context", "smooth", "context_dims"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise InputError(f"expected an integer >= 0, got {v!r}", field=name)
        for name in ("beam", "max_candidates"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or v < 1):
                raise InputError(f"expected a positive integer or none, got {v!r}", field=name)
        if self.metric not in ("state", "zscore"):
            raise InputError(f"expected 'state' or 'zscore', got {self.metric!r}", field="metric")
        if self.scope not in ("state", "all"):
            raise InputError(f"expected 'state' or 'all', got {self.scope!r}", field="scope")
        if self.scope == "all" and self.metric == "state":
            raise InputError("scope 'all' compares candidates of every state: use metric 'zscore'",
                             field="metric")
        if self.state_prior > 0 and self.scope != "all":
            raise InputError("a state prior weighs candidates of other states: use scope 'all'",
                             field="state_prior")
        if self.context_dims and self.metric != "zscore":
            raise InputError("context_dims projects one set of neighbourhoods: use metric 'zscore'",
                             field="context_dims")
        if self.context_whiten and self.context_dims == 0:
            raise InputError("context_whiten scales the leading directions: set context_dims",
                             field="context_whiten")

    @property
    def keep(self) -> int | None:
        """How many candidates a frame keeps at most (the beam or the cap; None: all)."""
        return min((n for n in (self.beam, self.max_candidates) if n is not None), default=None)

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
        if d.get("max_candidates") == 0:
            d["max_candidates"] = None
        return cls(**d)


PAPER = SynthOptions()


def plus_options(path: str | Path = MODEL_CONFIG) -> SynthOptions:
    """The ``avhmm+`` options from ``[synth.plus]`` of config/model.toml."""
    return SynthOptions.from_dict(load_model_config(path)["synth"]["plus"], source="[synth.plus]")


def options_for(method: str, path: str | Path = MODEL_CONFIG) -> SynthOptions:
    """The one method → options mapping: ``avhmm`` is the paper's (``PAPER``), ``avhmm+`` the
    measured variant of ``[synth.plus]``."""
    if method == "avhmm":
        return PAPER
    if method == "avhmm+":
        return plus_options(path)
    raise InputError(f"unknown method {method!r}; expected one of {', '.join(SYNTH_METHODS)}",
                     field="method")


def window_frames(A: np.ndarray, w: int) -> np.ndarray:
    """``(T, 2w+1, D)``: frames t−w..t+w of each t, the clip's first/last frame repeated at its ends."""
    if w == 0:
        return A[:, None, :]
    padded = np.concatenate([np.repeat(A[:1], w, 0), A, np.repeat(A[-1:], w, 0)])
    return np.stack([padded[k:k + len(A)] for k in range(2 * w + 1)], axis=1)


def take_neighbours(lengths: np.ndarray, w: int) -> np.ndarray:
    """``(N, 2w+1)`` indices of each training frame's ±w neighbours, clamped inside its take."""
    lengths = np.asarray(lengths, dtype=np.int64)
    starts = np.repeat(np.concatenate([[0], np.cumsum(lengths)[:-1]]), lengths)
    ends = starts + np.repeat(lengths, lengths) - 1
    i = np.arange(int(lengths.sum()))[:, None] + np.arange(-w, w + 1)[None, :]
    return np.clip(i, starts[:, None], ends[:, None])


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


def soft_average(marginals: np.ndarray, visual: np.ndarray, tau: float) -> np.ndarray:
    """Visual vectors averaged with weights ``exp(−(M − min M)/τ)`` (τ = 0: the cheapest one)."""
    if tau == 0:
        return visual[int(np.argmin(marginals))]
    w = np.exp(-(marginals - marginals.min()) / tau)
    return w @ visual / w.sum()


def soft_averages(M: np.ndarray, rows: np.ndarray, idx: np.ndarray, tau: float) -> np.ndarray:
    """``soft_average`` of every frame: marginals ``M`` (T, k) of the candidates ``idx`` (T, k),
    rows of ``rows`` → ``(T, columns)`` (the same averages up to rounding)."""
    W = np.exp(-(M - M.min(1, keepdims=True)) / tau)
    W /= W.sum(1, keepdims=True)
    out = np.empty((len(M), rows.shape[1]))
    step = max(1, (1 << 19) // max(1, idx.shape[1] * rows.shape[1]))   # gathered rows: 4 MiB
    for lo in range(0, len(M), step):
        out[lo:lo + step] = np.einsum("tk,tkc->tc", W[lo:lo + step], rows[idx[lo:lo + step]])
    return out


def cheapest(cost: np.ndarray, k: int, rtol: float = 1e-9) -> np.ndarray:
    """Indices of the ``k`` smallest of ``cost`` (k < len), in increasing index order of ties.

    Costs within ``rtol`` of the k-th smallest count as tied (training frames with identical audio
    neighbourhoods: a corpus's silent stretches give hundreds); the tied ones kept are an even
    sample of them, so the candidates do not depend on how the costs were computed (rounding,
    selection order) and their average is that of all the tied frames' faces, not of a few takes'.
    """
    v = np.partition(cost, k - 1)[k - 1]
    tol = rtol * max(1.0, abs(float(v)))
    below = np.flatnonzero(cost < v - tol)
    tied = np.flatnonzero(np.abs(cost - v) <= tol)
    need = k - len(below)
    if need == len(tied):
        return np.concatenate([below, tied])
    return np.concatenate([below, tied[np.linspace(0, len(tied) - 1, need).round().astype(np.intp)]])


def cheapest_rows(C: np.ndarray, k: int, rtol: float = 1e-9) -> np.ndarray:
    """``cheapest`` of each row of ``C`` (n, m > k): ``(n, k)`` column indices.

    Rows are a clip's consecutive frames, so the frames after the previous row's choice are
    good guesses: any k distinct columns cost at least the k-th smallest, so the largest of
    their costs bounds every cost ``cheapest`` can keep (the k-th smallest and its ties), and
    only the columns under that bound are searched: the same choice as the whole row's.
    """
    n, m = C.shape
    out = np.empty((n, k), dtype=np.intp)
    for i in range(n):
        row = C[i]
        if i == 0:
            out[i] = cheapest(row, k, rtol)
            continue
        u = float(row[(out[i - 1] + 1) % m].max())   # a shift modulo m: k distinct columns
        near = np.flatnonzero(row <= u + rtol * max(1.0, abs(u)))
        out[i] = near[cheapest(row[near], k, rtol)] if len(near) > k else near
    return out


def augment_rows(X: np.ndarray) -> np.ndarray:
    """``[-2x, ||x||², 1]`` for each row x of ``X`` (N, D): ``Synthesizer._costs``'s right side."""
    return np.ascontiguousarray(np.hstack([-2.0 * X, np.einsum("ij,ij->i", X, X)[:, None],
                                           np.ones((len(X), 1))]))


def reduction(X: np.ndarray, dims: int, whiten: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(center, projection (D, m))`` onto the ``dims`` leading principal directions of the rows
    ``X`` (N, D); with ``whiten`` each direction scaled to unit spread."""
    center = X.mean(0)
    evals, evecs = np.linalg.eigh(np.cov(X, rowvar=False, bias=True))
    order = np.argsort(evals)[::-1][:min(dims, X.shape[1])]
    proj = evecs[:, order]
    if whiten:
        proj = proj / np.sqrt(np.maximum(evals[order], 1e-12))
    return center, proj


# An event whose frames lie this far outside the chosen model's audio (``far_fraction``) is not
# matched frame by frame: replay and live render the model's state means along its Viterbi path
# instead (the action's typical trajectory, without the partition search that far-off audio
# misleads), and GV does not amplify it.
OOD_FALLBACK_FRACTION = 0.5


def far_fraction(model: AVHMM, A: np.ndarray) -> float:
    """Fraction of frames that no state's audio Gaussian would produce once in a million."""
    # chi2.ppf(q, d) is 2·gammaincinv(d/2, q), bit for bit; scipy.stats would add 0.5 s to
    # every `nsa synth` just to import it, scipy.special is loaded already
    from scipy.special import gammaincinv

    if len(A) == 0:
        return 0.0
    d2 = gauss.mahalanobis_sq(A, model.audio_means_, model.audio_chols()).min(1)
    return float(np.mean(d2 > 2.0 * gammaincinv(A.shape[1] / 2.0, 1.0 - 1e-6)))


@dataclass(frozen=True)
class Frames:
    """What synthesis gives per frame: ``params`` (T, d), ``markers`` (T, 30, 3) mm and, when the
    model carries the head stream, ``head`` (T, 6) head pose (``nsa.prep.headpose``), else None."""

    params: np.ndarray
    markers: np.ndarray
    head: np.ndarray | None

    def posed(self) -> np.ndarray:
        """The markers with the head motion put back (in the neutral head's frame); the
        retarget reads it from the skull markers and drives the neck."""
        return self.markers if self.head is None else apply_head_pose(self.markers, self.head)


def compensate_gv(X: np.ndarray, synths: Sequence[Synthesizer],
                  weights: np.ndarray | None = None) -> np.ndarray:
    """Markers ``X`` with GV compensation (``nsa.hmm.gv``) to ``gv_scale`` × the mean training GV
    of ``synths``' models (weighted by ``weights``, when given), when their options ask for it.
    GV works on marker groups; tracks (T, C, 1) have none, so they are returned as they are."""
    o = synths[0].options
    if not o.gv or X.shape[-1] != 3 or len(X) < 2:
        return X
    targets = [s.gv_target() for s in synths]
    return gv.compensate(X, {g: o.gv_scale * float(np.average([t[g] for t in targets], weights=weights))
                             for g in targets[0]}, names=synths[0].marker_names(X.shape[1]))


def combine_frames(synths: Sequence[Synthesizer], A: np.ndarray,
                   weights: Sequence[float] | None = None) -> Frames:
    """``avhmm+``'s top-n combination (``[bank] plus_top_n``): each model's synthesis of ``A``
    rendered without GV, averaged frame by frame (parameters, markers, head pose), then GV once on
    the average. GV on each model's output before averaging would see the average shrink the
    motion again (the models' motions are not in phase). GV is skipped when most of the models
    (by weight) find the clip far from their audio (``Synthesizer.warn_input``).

    ``weights`` (one per synthesiser, positive; None: equal) make the averages and the GV target
    weighted ones: replay's blend of an action's near-tied models (``nsa.live.choose.blend``)."""
    if not synths:
        raise InputError("expected at least one synthesiser to combine", field="synths")
    w = np.ones(len(synths)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(synths),) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise InputError(f"expected {len(synths)} positive finite weights, got {list(w)}", field="weights")
    frames = [s.render(s.synthesize_rows(A), whole_clip=False) for s in synths]
    # With equal weights np.average is np.mean bit for bit (a sum, then one division).
    X = np.average([f.markers for f in frames], 0, weights=w)
    if 2 * float(np.dot(w, [s._far for s in synths])) <= float(w.sum()):
        X = compensate_gv(X, synths, w)
    heads = [f.head for f in frames if f.head is not None]
    head = np.average(heads, 0, weights=w) if len(heads) == len(frames) else None
    return Frames(np.average([f.params for f in frames], 0, weights=w), X, head)


class Synthesizer:
    """Audio features ``(T, D)`` → PCA parameters ``(T, d)`` → markers ``(T, 30, 3)`` mm.

    ``preprocessor`` is the one the model's visual parameters came from (its ``inverse`` maps
    parameters back to markers); it may be None when only ``synthesize_params`` is used, or when
    ``options.detail`` renders from the model's stored markers.

    The low level picks (or soft-averages) training frames; whatever the model keeps beside each
    training frame comes along (``AVHMM.fit``'s passenger streams): its head pose (``Frames.head``)
    and, with ``options.detail``, its full-resolution markers instead of their PCA
    reconstruction. ``options.head``: ``synthesize`` and the fixed-lag ``push`` return the markers
    posed by the synthesised head motion (``Frames.posed``). ``options.gv`` then scales each marker group's motion to the training takes'
    global variance (``nsa.hmm.gv``; offline only: it needs the whole clip).
    """

    def __init__(self, model: AVHMM, preprocessor: Any = None, options: SynthOptions | None = None):
        model._fitted()
        self.model = model
        self.preprocessor = preprocessor
        self.options = options or PAPER
        self._warned = False
        self.capped_frames = 0   # frames whose partition was cut to max_candidates
        self._prepare()

    def _prepare(self) -> None:
        m, o = self.model, self.options
        V, A = m.train_visual_, m.train_audio_
        v_cov = np.atleast_2d(np.cov(V, rowvar=False, bias=True))
        v_cov[np.diag_indices_from(v_cov)] += m.min_covar
        self._visual_white = gauss.whiten(V, gauss.cholesky(v_cov[None])[0])
        self._mu, self._sd = A.mean(0), np.maximum(A.std(0), 1e-9)
        units = A if o.metric == "state" else (A - self._mu) / self._sd
        groups = [np.arange(len(A))] if o.scope == "all" else \
            [m.partition(k) for k in range(m.n_states)]
        self._reduce: tuple[np.ndarray, np.ndarray] | None = None
        self._idx, self._audio_white, self._chols = [], [], []
        self._group_visual: dict[int, np.ndarray] = {}
        # Each training frame's audio neighbourhood, (N, 2w+1, D), in the cost's own units.
        win = units[take_neighbours(m.lengths_, o.context)]
        if o.context_dims:
            self._reduce = reduction(self._whiten(win, None), o.context_dims, o.context_whiten)
        for k, idx in enumerate(groups):
            chol = m.audio_chols()[k] if o.metric == "state" else None
            self._idx.append(idx)
            self._chols.append(chol)
            self._audio_white.append(self._whiten(win[idx], chol))
        # A beam's costs in one product of augmented vectors (see _costs)
        self._augmented = [None if o.keep is None else augment_rows(x) for x in self._audio_white]
        self._weights = smoothing_weights(o.smooth)
        # The rows the low level outputs: visual parameters, then the passenger streams.
        d = m.n_visual_features_
        parts, self._markers_cols, self._head_cols = [V], None, None
        stored = getattr(m, "train_markers_", None)
        width = 0 if stored is None else stored.shape[1]
        if o.detail and stored is not None:
            self._markers_cols = slice(d, d + width)
            parts.append(stored)
        if hasattr(m, "train_head_"):
            start = d + (width if self._markers_cols else 0)
            self._head_cols = slice(start, start + 6)
            parts.append(m.train_head_)
        self._rows = np.hstack(parts) if len(parts) > 1 else V
        self._gv_target: dict[str, float] | None = None
        self._far = False

    def marker_names(self, n: int) -> tuple[str, ...]:
        """The names of the ``n`` markers this model's frames hold: its preprocessor's (a reduced
        marker set), else the canonical 30."""
        names = tuple(getattr(self.preprocessor, "markers_", MARKER_NAMES))
        if len(names) != n:
            raise InputError(f"the model's frames hold {n} markers but its preprocessor names {len(names)}",
                             field="markers")
        return names

    def gv_target(self) -> dict[str, float]:
        """The per-group GV of the model's training takes (their stored markers, or the PCA
        reconstruction of their parameters)."""
        if self._gv_target is None:
            m = self.model
            X = m.train_markers_ if hasattr(m, "train_markers_") else \
                self.to_markers(m.train_visual_).reshape(len(m.train_visual_), -1)
            X = np.asarray(X, dtype=np.float64)
            names = self.marker_names(X.shape[1] // 3)
            takes = np.split(X.reshape(-1, len(names), 3), np.cumsum(m.lengths_)[:-1])
            self._gv_target = gv.group_target(takes, names=names)
        return self._gv_target

    def render(self, R: np.ndarray, *, whole_clip: bool = True) -> Frames:
        """Rows of the low level (T, d + streams) → ``Frames``. GV needs the whole clip
        (``whole_clip``); a fixed-lag caller renders frame by frame without it. Nor is GV applied
        to a clip most of whose audio is far from the model's (``far_fraction`` > 0.5): the
        output is then the nearest training motion, which must not be amplified."""
        R = np.asarray(R, dtype=np.float64)
        d = self.model.n_visual_features_
        V = R[:, :d]
        if self._markers_cols is not None:
            X = R[:, self._markers_cols].reshape(len(R), -1, 3)
        else:
            X = self.to_markers(V)
        if whole_clip and not self._far:
            X = compensate_gv(X, [self])
        head = None if self._head_cols is None else R[:, self._head_cols]
        return Frames(V, X, head)

    def _whiten(self, W: np.ndarray, chol: np.ndarray | None) -> np.ndarray:
        """``(n, 2w+1, D)`` neighbourhoods → flat ``(n, (2w+1)·D)`` whitened, scaled by 1/√(2w+1)
        (with ``context_dims``: their coordinates in the leading directions, ``(n, m)``)."""
        n, k, D = W.shape
        flat = W.reshape(n * k, D) if chol is None else gauss.whiten(W.reshape(n * k, D), chol)
        flat = flat.reshape(n, k * D) / np.sqrt(k)
        if self._reduce is None:
            return flat
        center, proj = self._reduce
        return (flat - center) @ proj

    def clip_window(self, A: np.ndarray) -> np.ndarray:
        """The clip's audio neighbourhoods ``(T, 2w+1, D)`` in the cost's units (before whitening)."""
        if self.options.metric == "zscore":
            A = (A - self._mu) / self._sd
        return window_frames(A, self.options.context)

    # -- the two levels ------------------------------------------------------------------------
    def states(self, A: np.ndarray) -> np.ndarray:
        """High level: the audio HMM's Viterbi state path."""
        return self.model.decode(A)

    def _select(self, g: int, C: np.ndarray) -> list[Candidates]:
        """Each row of the audio costs ``C`` (frames, group g's frames) → that frame's candidates:
        the beam (``cheapest_rows``) or the whole partition."""
        idx, o = self._idx[g], self.options
        keep_n = o.keep
        if keep_n is not None and C.shape[1] > keep_n:
            if o.beam is None or o.beam > keep_n:   # the cap, not a beam asked for: report it
                self.capped_frames += len(C)
            top = cheapest_rows(C, keep_n)
            chosen = idx[top]
            return list(zip(chosen, np.take_along_axis(C, top, 1), self._visual_white[chosen]))
        # a whole partition: every frame in state g shares one array (a copy per frame is P x d)
        if g not in self._group_visual:
            self._group_visual[g] = self._visual_white[idx]
        return [(idx, c, self._group_visual[g]) for c in C]

    def _group(self, state: int) -> int:
        return 0 if self.options.scope == "all" else state

    def candidates(self, win_t: np.ndarray, state: int) -> Candidates:
        """Training frame indices, audio costs and whitened visual vectors of one frame's candidates."""
        g = self._group(state)
        w = self._whiten(win_t[None], self._chols[g])
        return self._select(g, self._prior(self._costs(g, w), [state]))[0]

    def _costs(self, g: int, w: np.ndarray) -> np.ndarray:
        """Audio costs ``(n, P)`` of whitened neighbourhoods ``w`` against group g's frames. With a
        beam, ``||q||² + ||x||² - 2 q·x`` is one product of ``[q, 1, ||q||²]`` and
        ``[-2x, ||x||², 1]`` (the same costs up to rounding: the elementwise passes over the
        (n, P) matrix cost more than the product at avhmm+'s 24 dimensions)."""
        aug = self._augmented[g]
        if aug is None:
            return viterbi.sq_dists(w, self._audio_white[g])
        q = np.hstack([w, np.ones((len(w), 1)), np.einsum("ij,ij->i", w, w)[:, None]])
        C = q @ aug.T
        return np.maximum(C, 0.0, out=C)

    def _prior(self, C: np.ndarray, states) -> np.ndarray:
        """Audio costs ``C`` (frames, candidates) plus ``state_prior`` for every candidate outside
        the decoded state's partition (scope "all": the state path as a prior, not a filter)."""
        lam = self.options.state_prior
        if lam == 0:
            return C
        return C + lam * (self.model.labels_[None, :] != np.asarray(states)[:, None])

    def all_candidates(self, W: np.ndarray, states: np.ndarray) -> list[Candidates]:
        """``candidates`` for every frame of a clip (its neighbourhoods ``W``, ``clip_window``),
        the audio costs of a state's frames in one product."""
        groups = np.array([self._group(int(s)) for s in states])
        out: list[Candidates] = [(np.empty(0, int), np.empty(0), np.empty((0, 0)))] * len(states)
        for g in np.unique(groups):
            frames = np.flatnonzero(groups == g)
            w = self._whiten(W[frames], self._chols[g])
            rows = max(1, (1 << 22) // max(1, len(self._idx[g])))  # bound the cost matrix
            for lo in range(0, len(frames), rows):
                C = self._prior(self._costs(g, w[lo:lo + rows]), states[frames[lo:lo + rows]])
                for t, c in zip(frames[lo:lo + rows], self._select(g, C)):
                    out[t] = c
        return out

    def low_level(self, W: np.ndarray, states: np.ndarray) -> np.ndarray:
        """Low level: the rows chosen at each frame ``(T, d + streams)`` (before smoothing)."""
        cands = self.all_candidates(W, states)
        unary, vis = [c[1] for c in cands], [c[2] for c in cands]
        Vtr = self._rows
        if self.options.soft == 0:
            _, path = viterbi.candidate_viterbi(unary, vis, self.options.weight)
            return Vtr[[c[0][i] for c, i in zip(cands, path)]]
        M = viterbi.candidate_min_marginals(unary, vis, self.options.weight)
        if len({len(c[0]) for c in cands}) == 1:   # a beam: every frame's average at once
            return soft_averages(np.asarray(M), Vtr, np.asarray([c[0] for c in cands]), self.options.soft)
        return np.stack([soft_average(m, Vtr[c[0]], self.options.soft) for m, c in zip(M, cands)])

    def warn_input(self, A: np.ndarray) -> None:
        """Log (once per synthesiser) when most of a clip is far from every state's audio."""
        if len(A) == 0:
            log.warning("empty clip: synthesising 0 frames")
            return
        far = far_fraction(self.model, A)
        self._far = far > OOD_FALLBACK_FRACTION
        if self._far and not self._warned:
            self._warned = True
            log.warning("%.0f%% of the clip's frames lie far outside the model's training audio; "
                        "the output is the nearest training motion, not a confident match",
                        100 * far)

    def synthesize_rows(self, A: np.ndarray) -> np.ndarray:
        """The low level's rows ``(T, d + streams)`` for audio features ``(T, D)``, smoothed."""
        A = self.model.check_audio(A)
        self.warn_input(A)
        if len(A) == 0:
            return np.empty((0, self._rows.shape[1]))
        # With scope "all" and no state prior the state path would not change the candidates.
        o = self.options
        states = self.states(A) if o.scope == "state" or o.state_prior > 0 else \
            np.zeros(len(A), dtype=int)
        R = self.low_level(self.clip_window(A), states)
        return smooth_path(R, self.options.smooth)

    def synthesize_params(self, A: np.ndarray) -> np.ndarray:
        """PCA parameters ``(T, d)`` synthesised from audio features ``(T, D)``."""
        return self.synthesize_rows(A)[:, :self.model.n_visual_features_]

    def synthesize_frames(self, A: np.ndarray) -> Frames:
        """Parameters, markers and head pose synthesised from audio features ``(T, D)``."""
        return self.render(self.synthesize_rows(A))

    def state_means(self, A: np.ndarray) -> np.ndarray:
        """The paper's named inferior baseline: each frame rendered as its state's visual mean."""
        return self.model.means_[self.states(A)]

    def to_markers(self, V: np.ndarray) -> np.ndarray:
        if self.preprocessor is None:
            raise InputError("no preprocessor given: cannot map parameters to markers",
                             field="preprocessor")
        if len(V) == 0:
            return np.empty((0, len(getattr(self.preprocessor, "markers_", MARKER_NAMES)), 3))
        return np.asarray(self.preprocessor.inverse(V))

    def output(self, frames: Frames) -> np.ndarray:
        """The markers a caller gets: posed by the head motion with ``options.head``."""
        return frames.posed() if self.options.head else frames.markers

    def synthesize(self, A: np.ndarray) -> np.ndarray:
        """Markers ``(T, 30, 3)`` in mm (the preprocessor's reference identity, head frame; with
        ``options.head`` moved by the synthesised head motion)."""
        return self.output(self.synthesize_frames(A))


def _state_rows(model: AVHMM, rows: np.ndarray) -> np.ndarray:
    """Per state, the row the fallback renders: its visual mean, then its training frames' mean
    passenger streams (zeros for a state with no training frame)."""
    d = model.n_visual_features_
    out = np.zeros((model.n_states, rows.shape[1]))
    for k in range(model.n_states):
        out[k, :d] = model.means_[k]
        idx = model.partition(k)
        if len(idx) and rows.shape[1] > d:
            out[k, d:] = rows[idx, d:].mean(0)
    return out


class FixedLagSynthesizer:
    """Online two-level synthesis: ``push(aₜ)`` returns the markers of frame ``t − lag``.

    The lag is split between the high-level Viterbi (decides the state of frame t − L₁ from the
    best partial path; L₁ ≥ the audio context w, whose look-ahead it provides), the low-level
    search (decides frame t − L₁ − L₂ from the candidates up to t − L₁) and the output smoothing
    (radius r). Each level runs the offline kernels' own ``*_step``, so a lag longer than the clip
    gives exactly the offline result once ``flush()`` is called.

    ``state_means``: the out-of-distribution fallback (``OOD_FALLBACK_FRACTION``): the low level
    renders each frame as its state's visual mean (``Synthesizer.state_means``; the passenger
    streams as their mean over the state's training frames) instead of searching the partition,
    with the same lag, so a switch between the two keeps the motion in time with the voice.
    """

    def __init__(self, model: AVHMM, preprocessor: Any = None, lag: int = 12,
                 options: SynthOptions | None = None, *, state_means: bool = False):
        if not isinstance(lag, (int, np.integer)) or lag < 0:
            raise InputError(f"expected an integer >= 0, got {lag!r}", field="lag")
        self.core = Synthesizer(model, preprocessor, options)
        self._state_rows = _state_rows(model, self.core._rows) if state_means else None
        o = self.core.options
        if lag < o.context + o.smooth:
            raise InputError(f"lag {lag} is shorter than the options' look-ahead (context "
                             f"{o.context} + smooth {o.smooth})", field="lag")
        self.lag = int(lag)
        self.radius = o.smooth
        self.lag_high = max(o.context, (self.lag - self.radius) // 2)
        self.lag_low = self.lag - self.radius - self.lag_high
        self._log_start, self._log_trans = model.log_params()
        self.reset()

    @property
    def state_means(self) -> bool:
        """Whether this is the state-means fallback (class docstring)."""
        return self._state_rows is not None

    def fallback(self) -> FixedLagSynthesizer:
        """This synthesiser's ``state_means`` twin, sharing its set-up (the costly part); it never
        calls the shared core's search, so the two may run in different threads."""
        twin = copy.copy(self)
        twin._state_rows = _state_rows(self.core.model, self.core._rows)
        twin.reset()
        return twin

    def reset(self) -> None:
        """Forget the clip so far (a new utterance starts)."""
        w = self.core.options.context
        self._n = 0
        self._delta: np.ndarray | None = None
        self._hbacks: collections.deque = collections.deque(maxlen=max(self.lag_high, 1))
        self._audio: collections.deque = collections.deque(maxlen=2 * w + self.lag_high + 1)
        self._first: np.ndarray | None = None
        self._pending = 0  # frames waiting for their state (the newest lag_high ones)
        self._acc: np.ndarray | None = None
        self._prev_vis: np.ndarray | None = None
        self._low: collections.deque = collections.deque()  # (idx, back, unary, vis, acc)
        self._committed: list[np.ndarray] = []
        self._emitted = 0

    # -- high level ----------------------------------------------------------------------------
    def _window(self, u: int) -> np.ndarray:
        """Audio neighbourhood of frame u from the buffer (first/last frame repeated at the ends)."""
        w = self.core.options.context
        newest = self._n - 1
        oldest = newest - len(self._audio) + 1
        rows = []
        for j in range(u - w, u + w + 1):
            j = min(max(j, 0), newest)
            rows.append(self._audio[j - oldest] if j >= oldest else self._first)
        return self.core.clip_window(np.asarray(rows))[w]

    def _push_high(self, a: np.ndarray) -> None:
        m = self.core.model
        lf = gauss.log_gaussian(a[None], m.audio_means_, m.audio_chols())[0]
        if self._delta is None:
            self._delta = self._log_start + lf
            self._first = a
        else:
            self._delta, back = viterbi.viterbi_step(self._delta, self._log_trans, lf)
            self._hbacks.append(back)
        self._audio.append(a)
        self._n += 1
        self._pending += 1
        if self._pending > self.lag_high:
            state = int(np.argmax(self._delta))
            for back in reversed(list(self._hbacks)[-self.lag_high:] if self.lag_high else []):
                state = int(back[state])
            u = self._n - 1 - self.lag_high
            self._pending -= 1
            self._push_low(self._window(u), state)

    def _flush_high(self) -> None:
        n = self._pending
        if n == 0:
            return
        assert self._delta is not None  # frames are pending, so one was pushed
        backs = list(self._hbacks)[-(n - 1):] if n > 1 else []
        path = viterbi.backtrack(int(np.argmax(self._delta)), backs)
        for k, s in enumerate(path):
            self._push_low(self._window(self._n - n + k), int(s))
        self._pending = 0

    # -- low level -----------------------------------------------------------------------------
    def _push_low(self, win: np.ndarray, state: int) -> None:
        if self._state_rows is not None:  # the fallback: no search, the same lag
            self._low.append(self._state_rows[state])
            if len(self._low) > self.lag_low:
                self._committed.append(self._low.popleft())
            return
        idx, cost, vis = self.core.candidates(win, state)
        if self._acc is None or self._prev_vis is None:
            self._acc, back = np.asarray(cost, dtype=float), None
        else:
            self._acc, back = viterbi.candidate_step(self._acc, self._prev_vis, cost, vis,
                                                     self.core.options.weight)
        self._prev_vis = vis
        self._low.append((idx, back, cost, vis, self._acc))
        if len(self._low) > self.lag_low:
            self._commit_low(1)

    def _decide(self, n: int) -> list[np.ndarray]:
        """Visual vectors of the oldest ``n`` frames in the low-level window, given all of it."""
        o, items = self.core.options, list(self._low)
        Vtr = self.core._rows
        if o.soft == 0:
            i = int(np.argmin(items[-1][4]))
            chosen = [items[-1][0][i]]
            for k in range(len(items) - 1, 0, -1):
                i = int(items[k][1][i])
                chosen.append(items[k - 1][0][i])
            return [Vtr[f] for f in reversed(chosen)][:n]
        beta = np.zeros(len(items[-1][2]))
        out = [soft_average(items[-1][4], Vtr[items[-1][0]], o.soft)]
        for k in range(len(items) - 2, -1, -1):
            nxt = items[k + 1]
            beta = viterbi.candidate_step(nxt[2] + beta, nxt[3], np.zeros(len(items[k][2])),
                                          items[k][3], o.weight)[0]
            out.append(soft_average(items[k][4] + beta, Vtr[items[k][0]], o.soft))
        return list(reversed(out))[:n]

    def _commit_low(self, n: int) -> None:
        for v in self._decide(n):
            self._committed.append(v)
            self._low.popleft()

    def _flush_low(self) -> None:
        if self._state_rows is not None:
            self._committed.extend(self._low)
            self._low.clear()
        elif self._low:
            self._commit_low(len(self._low))

    # -- smoothing and output ------------------------------------------------------------------
    def _ready(self, final: bool) -> list[np.ndarray]:
        out, r, n = [], self.radius, len(self._committed)
        while self._emitted < n and (final or self._emitted + r < n):
            j = self._emitted
            lo = max(0, j - r)
            window = np.asarray(self._committed[lo:min(n, j + r + 1)])
            out.append(_smooth_frame(window, j - lo, self.core._weights, r) if r else window[j - lo])
            self._emitted += 1
        # Frames older than the smoothing window are no longer needed.
        drop = self._emitted - r
        if not final and drop > 4 * (r + 1):
            del self._committed[:drop]
            self._emitted -= drop
        return out

    def _push_row(self, a_t: np.ndarray) -> np.ndarray | None:
        a = np.asarray(a_t, dtype=float).reshape(-1)
        self.core.model.check_audio(a[None])
        self._push_high(a)
        ready = self._ready(final=False)
        return ready[0] if ready else None

    def _flush_rows(self) -> np.ndarray:
        self._flush_high()
        self._flush_low()
        ready = self._ready(final=True)
        out = np.asarray(ready).reshape(len(ready), self.core._rows.shape[1])
        self.reset()
        return out

    def push_params(self, a_t: np.ndarray) -> np.ndarray | None:
        """Feed one audio frame; return the PCA parameters of frame t − lag once there is one."""
        r = self._push_row(a_t)
        return None if r is None else r[:self.core.model.n_visual_features_]

    def push_frame(self, a_t: np.ndarray) -> Frames | None:
        """Feed one audio frame; return frame t − lag (markers, head pose) once there is one.
        No GV here: it needs the whole clip."""
        r = self._push_row(a_t)
        return None if r is None else self.core.render(r[None], whole_clip=False)

    def push(self, a_t: np.ndarray) -> np.ndarray | None:
        """Feed one audio frame; return the markers ``(30, 3)`` of frame t − lag, or None."""
        f = self.push_frame(a_t)
        return None if f is None else self.core.output(f)[0]

    def flush_params(self) -> np.ndarray:
        """End of the utterance: the parameters of every frame not yet returned ``(n, d)``."""
        return self._flush_rows()[:, :self.core.model.n_visual_features_]

    def flush_frames(self) -> Frames:
        """End of the utterance: every frame not yet returned, then reset."""
        return self.core.render(self._flush_rows(), whole_clip=False)

    def flush(self) -> np.ndarray:
        """End of the utterance: the markers of every frame not yet returned ``(n, 30, 3)``."""
        return self.core.output(self.flush_frames())
