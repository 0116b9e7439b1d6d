"""Preprocessing for tracks takes (blendshape weights, a rig's controls, EMA coordinates).

A tracks take has ``C`` named channels in their own units instead of 30 markers. It goes
through the same chain as markers minus what only markers need: there is no skull to align and
no head pose to remove, so ``align`` is the identity; identity normalisation is the same pure
shift (each performer's mean frame onto the reference performer's); PCA keeps ``variance``.

Shapes: the channels are carried as ``(T, C, 1)`` -- C one-dimensional "points", the way markers
are 30 three-dimensional points -- so the evaluation's per-point RMS (root of the mean over
frames and points of the squared distance) is the RMS in track units over frames and channels,
and the synthesiser's outputs keep one layout. ``inverse`` returns ``(T, C, 1)``; a writer
squeezes it to ``(T, C)``.

No per-channel scaling: PCA runs on the channels in their own units. The evaluation measures
RMS in those units, and unscaled PCA is the projection that keeps the most of exactly that
error; standardising would give a channel that hardly moves (a blendshape a capture barely
uses, a sensor's noise) as much weight as the jaw, spending components on noise. A data set
whose channels mix units (degrees and mm) should select channels of one unit (the manifest's
``channels`` column) -- that is a property of the data, not something scaling can repair.

The PCA parameters get one global unit (``ScaledPCA``): scaled so that their total standard
deviation is ``PARAM_RMS``. Markers' parameters are millimetres (a face's total ~20); tracks'
would be blendshape weights (~1), and the HMM's absolute floors (config/model.toml ``min_covar``,
hmmlearn's covariance prior) then swamp them: EM with 20 states on two takes of weights fails
with non-positive-definite covariances at a scale of 20 and works from 30 up. One constant for all
channels changes no relative weighting, and nothing measured depends on it (synthesis compares
visual vectors under their own covariance; kNN and ridge are equivariant; ``inverse`` undoes it).

``TracksPreprocessor`` follows the estimator contract (``fit`` returns self, fitted attributes
end in ``_``) and stores as plain arrays under the same prefix as ``Preprocessor``, with
``<prefix>kind = "tracks"`` and the channel names, so a model file records what it was trained on.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from nsa.errors import InputError, ModelFileError
from nsa.io.mocap import Tracks, read_tracks
from nsa.prep.markers import resample_frames
from nsa.prep.pca import PCA

log = logging.getLogger(__name__)

KIND = "tracks"
#: Total standard deviation of the PCA parameters of a tracks data set (see the module docstring).
PARAM_RMS = 100.0


class ScaledPCA(PCA):
    """``PCA`` whose parameters are multiplied by ``scale_`` (one constant: a unit, not a weighting)."""

    scale_: float = 1.0

    def transform(self, X: np.ndarray) -> np.ndarray:
        return super().transform(X) * self.scale_

    def inverse(self, V: np.ndarray) -> np.ndarray:
        return super().inverse(np.asarray(V, dtype=np.float64) / self.scale_)


def preprocessor_kind(preprocessor: Any) -> str:
    """``"tracks"`` for a :class:`TracksPreprocessor`, ``"markers"`` for anything else."""
    return KIND if isinstance(preprocessor, TracksPreprocessor) else "markers"


def take_channels(takes: Sequence[Any]) -> tuple[str, ...] | None:
    """The channel names shared by tracks ``takes`` (``TakeData.channels``), None for marker takes;
    a mix of kinds, or of channel sets, is an InputError naming the first take that differs."""
    first = tuple(getattr(takes[0], "channels", ()) or ())
    for tk in takes[1:]:
        ch = tuple(getattr(tk, "channels", ()) or ())
        if bool(ch) != bool(first):
            raise InputError("a data set mixes marker and tracks takes; train on one kind",
                             field=getattr(tk, "take_id", None))
        if ch != first:
            missing = [c for c in first if c not in ch]
            extra = [c for c in ch if c not in first]
            raise InputError(f"channels differ from the first take's (missing {missing}, extra {extra})",
                             field=getattr(tk, "take_id", None))
    return first or None


def _check(values: np.ndarray, n: int | None = None) -> np.ndarray:
    x = np.asarray(values, dtype=np.float64)
    if x.ndim == 2:
        x = x[:, :, None]
    if x.ndim != 3 or x.shape[2] != 1 or (n is not None and x.shape[1] != n):
        raise InputError(f"expected tracks (T, {n if n is not None else 'C'}) or (T, C, 1), got {x.shape}",
                         field="tracks")
    if not np.isfinite(x).all():
        raise InputError("tracks contain NaN or inf; import through nsa.dataset (it fills short gaps)",
                         field="tracks")
    return x


class TracksPreprocessor:
    """Identity shift onto ``reference`` (default: first performer in sorted order), then PCA."""

    kind = KIND

    def __init__(self, variance: float = 0.95, reference: str | None = None,
                 max_components: int | None = None):
        self.variance = variance
        self.reference = reference
        self.max_components = max_components

    def fit(self, takes: Sequence[Any]) -> TracksPreprocessor:
        """``takes``: objects with ``markers`` (T, C, 1) values, ``channels`` and ``performer``."""
        if not takes:
            raise InputError("TracksPreprocessor.fit needs at least one take", field="takes")
        channels = take_channels(takes)
        if channels is None:
            raise InputError("TracksPreprocessor needs tracks takes (channels named)", field="takes")
        by_perf: dict[str, list[np.ndarray]] = {}
        for tk in takes:
            by_perf.setdefault(tk.performer, []).append(_check(tk.markers, len(channels)))
        ref = self.reference or sorted(by_perf)[0]
        if ref not in by_perf:
            raise InputError(f"reference performer {ref!r} is not among {sorted(by_perf)}", field="reference")
        means = {p: np.concatenate(xs).mean(axis=0) for p, xs in by_perf.items()}
        self.channels_ = channels
        self.reference_ = ref
        self.performers_ = tuple(sorted(by_perf))
        self.offsets_ = np.stack([means[ref] - means[p] for p in self.performers_])
        X = np.concatenate([np.concatenate(by_perf[p]) + self.offsets_[i][None]
                            for i, p in enumerate(self.performers_)]).reshape(-1, len(channels))
        pca = ScaledPCA(self.variance, self.max_components)
        pca.fit(X)
        pca.scale_ = PARAM_RMS / max(float(np.sqrt(pca.explained_variance_.sum())), 1e-12)
        self.pca_ = pca
        self.n_components_ = self.pca_.n_components_
        log.info("tracks preprocessor: %d performers, %d frames, %d channels, %d PCA components "
                 "keep %.1f%%", len(by_perf), X.shape[0], len(channels), self.n_components_,
                 100 * self.pca_.explained_variance_ratio_.sum())
        return self

    def _require_fit(self) -> None:
        if not hasattr(self, "pca_"):
            raise RuntimeError("TracksPreprocessor is not fitted; call fit(takes) or from_arrays(...) first")

    def align(self, values: np.ndarray) -> tuple[np.ndarray, None]:
        """Tracks have no head pose to remove: the values as ``(T, C, 1)``, and no transform."""
        self._require_fit()
        return _check(values, len(self.channels_)), None

    def offset_for(self, performer: str, aligned: np.ndarray | None = None) -> np.ndarray:
        """The identity shift ``(C, 1)`` of ``performer``; for one not seen in ``fit``, the shift
        of ``aligned`` (their frames) onto the reference mean."""
        self._require_fit()
        if performer in self.performers_:
            return self.offsets_[self.performers_.index(performer)]
        if aligned is None:
            raise InputError(f"performer {performer!r} was not in training; give their frames",
                             field="performer")
        return self.pca_.mean_.reshape(-1, 1) - _check(aligned).mean(axis=0)

    def normalise_markers(self, values: np.ndarray, performer: str) -> np.ndarray:
        """Identity-normalised tracks ``(T, C, 1)``: what synthesis is compared against."""
        x, _ = self.align(values)
        return x + self.offset_for(performer, x)[None]

    def transform(self, values: np.ndarray, performer: str) -> np.ndarray:
        """Tracks (T, C) or (T, C, 1) -> PCA parameters V (T, d)."""
        x = self.normalise_markers(values, performer)
        return self.pca_.transform(x.reshape(len(x), -1))

    def inverse(self, V: np.ndarray) -> np.ndarray:
        """PCA parameters (T, d) -> tracks ``(T, C, 1)`` in the reference performer's identity."""
        self._require_fit()
        V = np.asarray(V, dtype=np.float64)
        if V.ndim != 2 or V.shape[1] != self.n_components_:
            raise InputError(f"expected V (T, {self.n_components_}), got {V.shape}", field="V")
        return self.pca_.inverse(V).reshape(len(V), len(self.channels_), 1)

    @property
    def mean_face_(self) -> np.ndarray:
        """The reference performer's mean frame ``(C, 1)``."""
        self._require_fit()
        return self.pca_.mean_.reshape(-1, 1)

    # --- storage ----------------------------------------------------------------------------
    def to_arrays(self, prefix: str = "prep_") -> dict[str, np.ndarray]:
        self._require_fit()
        return {
            f"{prefix}kind": np.array(KIND),
            f"{prefix}config": np.array([self.variance,
                                         -1 if self.max_components is None else self.max_components]),
            f"{prefix}reference": np.array(self.reference_),
            f"{prefix}channels": np.array(self.channels_),
            f"{prefix}performers": np.array(self.performers_),
            f"{prefix}offsets": self.offsets_,
            f"{prefix}pca_mean": self.pca_.mean_,
            f"{prefix}pca_components": self.pca_.components_,
            f"{prefix}pca_explained_variance": self.pca_.explained_variance_,
            f"{prefix}pca_explained_variance_ratio": self.pca_.explained_variance_ratio_,
            f"{prefix}param_scale": np.array(self.pca_.scale_),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, Any], prefix: str = "prep_") -> TracksPreprocessor:
        try:
            a = {k[len(prefix):]: np.asarray(arrays[k]) for k in arrays if k.startswith(prefix)}
            if str(a["kind"]) != KIND:
                raise ModelFileError(f"stored preprocessor is of kind {str(a['kind'])!r}, not tracks",
                                     field=f"{prefix}kind")
            variance, maxc = (float(v) for v in a["config"])
            self = cls(variance, str(a["reference"]), None if maxc < 0 else int(maxc))
            self.reference_ = str(a["reference"])
            self.channels_ = tuple(str(c) for c in a["channels"].reshape(-1))
            self.performers_ = tuple(str(p) for p in a["performers"].reshape(-1))
            self.offsets_ = a["offsets"].astype(np.float64)
            pca = ScaledPCA(variance, self.max_components)
            pca.scale_ = float(a["param_scale"])
            pca.mean_ = a["pca_mean"].astype(np.float64)
            pca.components_ = a["pca_components"].astype(np.float64)
            pca.explained_variance_ = a["pca_explained_variance"].astype(np.float64)
            pca.explained_variance_ratio_ = a["pca_explained_variance_ratio"].astype(np.float64)
            pca.n_components_ = pca.components_.shape[0]
            self.pca_ = pca
            self.n_components_ = pca.n_components_
        except KeyError as e:
            raise ModelFileError(f"stored tracks preprocessor lacks array {prefix}{e.args[0]}") from e
        c = len(self.channels_)
        if self.offsets_.shape != (len(self.performers_), c, 1) or pca.components_.shape[1] != c or \
                not (np.isfinite(pca.scale_) and pca.scale_ > 0):
            raise ModelFileError(f"stored tracks preprocessor arrays have inconsistent shapes "
                                 f"(offsets {self.offsets_.shape}, components {pca.components_.shape}, "
                                 f"{c} channels)")
        return self


# --- the import chain ---------------------------------------------------------------------------
def fill_track_gaps(values: np.ndarray, names: Sequence[str], max_gap_frames: int,
                    path: Any = None) -> np.ndarray:
    """Linearly interpolate runs of missing samples (NaN) up to ``max_gap_frames`` per channel;
    a longer run is an InputError naming the channel and the frames."""
    out = np.array(values, dtype=np.float64)
    t = np.arange(len(out))
    for j, name in enumerate(names):
        bad = np.isnan(out[:, j])
        if not bad.any():
            continue
        edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        longest = int(np.argmax(ends - starts))
        if ends[longest] - starts[longest] > max_gap_frames:
            raise InputError(f"channel {name} is missing for {ends[longest] - starts[longest]} frames "
                             f"({starts[longest]}..{ends[longest] - 1}); at most {max_gap_frames} "
                             f"are interpolated", path=path, field=name)
        out[bad, j] = np.interp(t[bad], t[~bad], out[~bad, j])
    return out


def load_tracks(path: Any, fps: float = 60, channels: Sequence[str] | None = None,
                max_gap_s: float = 0.25) -> Tracks:
    """Read a tracks CSV (``nsa.io.mocap.read_tracks``; ``channels``: names or patterns, default
    all), fill short gaps, resample to ``fps``: the tracks twin of ``nsa.prep.markers.load_markers``."""
    tr = read_tracks(path, channels)
    values = fill_track_gaps(tr.values, tr.names, max(1, int(round(max_gap_s * tr.fps))), tr.path)
    return replace(tr, values=resample_frames(values, tr.fps, fps), fps=float(fps), source_fps=tr.fps)
