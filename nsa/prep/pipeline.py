"""The preprocessing chain of PAPER_NOTES steps 1-3: align, normalise identity, PCA.

``Preprocessor`` follows the estimator contract: hyper-parameters in ``__init__``, ``fit``
returns ``self``, fitted attributes end in ``_``. It stores as plain arrays (``to_arrays`` /
``from_arrays``) so a model file can keep it in an ``.npz`` without pickle.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from nsa.errors import InputError, ModelFileError
from nsa.markers import MARKER_NAMES, RIGID_MARKERS, indices, missing_and_extra
from nsa.prep.align import Similarity, align_to_reference, procrustes_mean, umeyama
from nsa.prep.headframe import CANONICAL_FACE
from nsa.prep.identity import identity_offsets, identity_residual
from nsa.prep.pca import PCA

log = logging.getLogger(__name__)


class HasMarkers(Protocol):
    """What ``fit`` needs of a take (``nsa.dataset.TakeData`` has it)."""

    @property
    def markers(self) -> np.ndarray: ...

    @property
    def performer(self) -> str: ...


#: Below this ratio of the second to the first singular value of the centred skull markers they
#: are (nearly) on one line: the rotation about that line is then undetermined.
COLLINEAR_RATIO = 0.05


def _check_markers(markers: np.ndarray, n: int) -> np.ndarray:
    x = np.asarray(markers, dtype=np.float64)
    if x.ndim != 3 or x.shape[1:] != (n, 3):
        raise InputError(f"expected markers (T, {n}, 3), got {x.shape}", field="markers")
    if not np.isfinite(x).all():
        raise InputError("markers contain NaN or inf; import through nsa.prep.markers.load_markers "
                         "(it fills short gaps)", field="markers")
    return x


def take_markers(takes: Sequence[Any], path: Any = None) -> tuple[str, ...]:
    """The marker names every take shares (``TakeData.marker_names``; takes without the attribute
    carry the canonical 30). A take whose markers differ from the first take's is an InputError
    naming it and the difference: one model is one marker layout."""
    first = tuple(getattr(takes[0], "marker_names", MARKER_NAMES))
    for tk in takes[1:]:
        names = tuple(getattr(tk, "marker_names", MARKER_NAMES))
        if names != first:
            missing, extra = missing_and_extra(names, first)
            raise InputError(f"take {getattr(tk, 'take_id', '?')} has other markers than the first take "
                             f"{getattr(takes[0], 'take_id', '?')} (missing {missing}, extra {extra}); every "
                             f"take of a set needs the same markers", path=path, field="markers")
    return first


def check_markers_match(have: Sequence[str], model: Sequence[str], what: str) -> None:
    """``what`` (a take, a data set) holds the markers ``have``; a model trained on ``model`` can
    only be scored, prepared or retargeted on the same markers: else an InputError naming both."""
    if tuple(have) != tuple(model):
        missing, extra = missing_and_extra(have, model)
        raise InputError(f"{what} has {len(have)} markers but the model was trained on {len(model)} "
                         f"(the {what} lacks {missing}, has extra {extra})", field="markers")


def skull_markers(names: Sequence[str], rigid: Sequence[str] = RIGID_MARKERS,
                  skull: np.ndarray | None = None, *, path: str | Path | None = None,
                  mapping: str | Path | None = None) -> tuple[str, ...]:
    """The ``rigid`` markers among ``names`` that alignment fits on; fewer than three, or three or
    more on one line (in ``skull``, their (N, 3) positions; default the canonical face's), is an
    InputError saying which are present and what is needed (naming ``path``, the capture whose
    markers these are, and ``mapping``, the mapping file or name it was read with, when given)."""
    present = tuple(n for n in rigid if n in names)
    need = f"alignment needs at least 3 skull markers not on one line, of {', '.join(rigid)}"
    if len(present) < 3:
        # A shipped mapping (a bare name) is edited in a copy: say where the line goes
        where = "the capture mapping" if mapping is None else \
            f"a copy of mapping {str(mapping)!r}, used instead of it" if not Path(mapping).suffix else \
            f"the capture mapping {str(mapping)!r}"
        raise InputError(f"{need}; the takes have {', '.join(present) or 'none'} "
                         f"({len(names)} markers). If they are already in head space (a head-mounted "
                         f"camera, a solver's stabilised export), say so with align = \"none\" in "
                         f"{where}", path=path, field="markers")
    pts = CANONICAL_FACE[indices(present)] if skull is None else np.asarray(skull, dtype=np.float64)
    sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    if sv[1] < COLLINEAR_RATIO * sv[0]:
        raise InputError(f"{need}; the takes' {', '.join(present)} lie on one line", field="markers")
    return present


ALIGN_MODES = ("skull", "none")


def take_alignment(takes: Sequence[Any]) -> str:
    """How the takes are to be aligned: ``"skull"`` (per frame, on the skull markers) or
    ``"none"`` (their capture mapping says they are already in head space: ``TakeData.align``).
    Takes that disagree are an InputError naming the first that differs: one model, one head frame."""
    first = getattr(takes[0], "align", "skull")
    for tk in takes[1:]:
        if getattr(tk, "align", "skull") != first:
            raise InputError(f"take {getattr(tk, 'take_id', '?')} has align = {getattr(tk, 'align', 'skull')!r} "
                             f"but the first take {getattr(takes[0], 'take_id', '?')} has {first!r}; every take "
                             "of a set needs the same alignment (the capture mapping's align)", field="align")
    return str(first)


class Preprocessor:
    """Align (Umeyama on ``rigid`` markers), normalise identity onto ``reference``, then PCA.

    ``reference``: the performer whose identity and head frame everything is mapped to (default:
    the first performer in sorted order). ``scale``: see :func:`nsa.prep.align.align_to_reference`.

    The takes' markers (``markers_``, canonical order) are the canonical 30 or any subset of them
    that keeps three skull markers not on one line (:func:`skull_markers`); alignment fits on the
    ``rigid`` markers present (``rigid_``).

    Takes whose capture mapping says ``align = "none"`` (already in head space: ``align_`` is
    ``"none"``) need no skull marker: the per-frame fit is skipped, and one rigid transform for the
    whole set (``head_transform_``, (4, 3): R's rows, then t) places the reference performer's mean
    face on the canonical face's same markers, as the skull fit places its mean skull, so the
    output is in the same head frame; ``rigid_`` is empty and ``align`` returns no head pose.
    """

    def __init__(self, variance: float = 0.95, reference: str | None = None,
                 rigid: Sequence[str] = RIGID_MARKERS, scale: str = "take", identity_tol: float = 1e-6,
                 max_components: int | None = None):
        self.variance = variance
        self.reference = reference
        self.rigid = tuple(rigid)
        self.scale = scale
        self.identity_tol = identity_tol
        self.max_components = max_components

    # --- fitting ----------------------------------------------------------------------------------
    def fit(self, takes: Sequence[HasMarkers]) -> Preprocessor:
        if not takes:
            raise InputError("Preprocessor.fit needs at least one take", field="takes")
        names = take_markers(takes)
        by_perf: dict[str, list[np.ndarray]] = {}
        for tk in takes:
            by_perf.setdefault(tk.performer, []).append(_check_markers(tk.markers, len(names)))
        ref = self.reference or sorted(by_perf)[0]
        if ref not in by_perf:
            raise InputError(f"reference performer {ref!r} is not among {sorted(by_perf)}", field="reference")
        ref_frames = np.concatenate(by_perf[ref])
        self.reference_ = ref
        self.markers_ = names
        self.align_ = take_alignment(takes)
        if self.align_ == "none":
            self.rigid_, self.rigid_idx_ = (), np.zeros(0, dtype=np.int64)
            # Already in head space: one rigid placement of the reference's mean face on the
            # canonical face (no scale: the capture's mm stay mm), no per-frame transform.
            _, R, t = umeyama(ref_frames.mean(axis=0), CANONICAL_FACE[indices(names)], with_scale=False)
            self.head_transform_ = np.vstack([R, t[None]])
            self.ref_shape_ = ref_frames.mean(axis=0) @ R.T + t
        else:
            present = [names.index(n) for n in self.rigid if n in names]
            record = getattr(takes[0], "record", None)  # a data set's take: name its file and mapping
            self.rigid_ = skull_markers(names, self.rigid, ref_frames[0, present] if present else None,
                                        path=getattr(record, "motion", None), mapping=getattr(record, "mapping", None))
            rig = [names.index(n) for n in self.rigid_]
            self.rigid_idx_ = np.asarray(rig)
            # The reference's mean skull, placed rigidly on the canonical face so that aligned
            # markers are in the head frame of nsa.prep.headframe whatever the capture's axes.
            mean_skull = procrustes_mean(ref_frames[:, rig])
            s, R, t = umeyama(mean_skull, CANONICAL_FACE[indices(self.rigid_)], with_scale=False)
            self.ref_shape_ = mean_skull @ R.T + t
        aligned: dict[str, np.ndarray] = {}
        residuals = []
        for p, xs in by_perf.items():
            outs = [self.align(x) for x in xs]
            aligned[p] = np.concatenate([a for a, _ in outs])
            residuals += [s.residual_mm for _, s in outs if s is not None]
        # NaN: no skull fit, so no residual to report (align = "none")
        self.align_residual_mm_ = float(np.sqrt(np.mean(np.concatenate(residuals) ** 2))) if residuals \
            else float("nan")
        offsets, self.identity_iterations_ = identity_offsets(aligned, ref, tol=self.identity_tol)
        self.identity_residual_mm_ = identity_residual(aligned, offsets, ref)
        self.performers_ = tuple(sorted(offsets))
        self.offsets_ = np.stack([offsets[p] for p in self.performers_])
        X = np.concatenate([(aligned[p] + offsets[p]).reshape(-1, 3 * len(names)) for p in self.performers_])
        self.pca_ = PCA(self.variance, self.max_components).fit(X)
        self.n_components_ = self.pca_.n_components_
        log.info("preprocessor: %d performers, %d frames, %s, %d PCA components keep %.1f%%", len(by_perf),
                 X.shape[0], "alignment skipped (align = none: already in head space)" if self.align_ == "none"
                 else f"alignment residual {self.align_residual_mm_:.3f} mm", self.n_components_,
                 100 * self.pca_.explained_variance_ratio_.sum())
        return self

    def _require_fit(self) -> None:
        if not hasattr(self, "pca_"):
            raise RuntimeError("Preprocessor is not fitted; call fit(takes) or from_arrays(...) first")

    # --- per-take operations ----------------------------------------------------------------------
    def align(self, markers: np.ndarray) -> tuple[np.ndarray, Similarity | None]:
        """Head pose out: frames in the reference head frame, and the fitted transforms (None for
        takes already in head space: there is no head pose to remove)."""
        if not hasattr(self, "ref_shape_"):
            self._require_fit()
        x = _check_markers(markers, len(self.markers_))
        if self.align_ == "none":
            return x @ self.head_transform_[:3].T + self.head_transform_[3], None
        return align_to_reference(x, self.ref_shape_, list(self.rigid_idx_), self.scale)

    def offset_for(self, performer: str, aligned: np.ndarray | None = None) -> np.ndarray:
        """The identity shift of ``performer``; for one not seen in ``fit``, the shift that moves
        the mean of ``aligned`` (the given frames) onto the reference mean face."""
        self._require_fit()
        if performer in self.performers_:
            return self.offsets_[self.performers_.index(performer)]
        if aligned is None:
            raise InputError(f"performer {performer!r} was not in training; give their frames",
                             field="performer")
        ref_mean = self.pca_.mean_.reshape(-1, 3)
        return ref_mean - aligned.mean(axis=0)

    def normalise_markers(self, markers: np.ndarray, performer: str) -> np.ndarray:
        """Aligned + identity-normalised markers (T, M, 3): what synthesis is compared against."""
        aligned, _ = self.align(markers)
        return aligned + self.offset_for(performer, aligned)[None]

    def transform(self, markers: np.ndarray, performer: str) -> np.ndarray:
        """Markers (T, M, 3) -> PCA parameters V (T, d)."""
        x = self.normalise_markers(markers, performer)
        return self.pca_.transform(x.reshape(x.shape[0], -1))

    def inverse(self, V: np.ndarray) -> np.ndarray:
        """PCA parameters (T, d) -> markers (T, M, 3) in the reference identity's head frame."""
        self._require_fit()
        V = np.asarray(V, dtype=np.float64)
        if V.ndim != 2 or V.shape[1] != self.n_components_:
            raise InputError(f"expected V (T, {self.n_components_}), got {V.shape}", field="V")
        return self.pca_.inverse(V).reshape(V.shape[0], -1, 3)

    @property
    def mean_face_(self) -> np.ndarray:
        """The reference performer's mean aligned face (M, 3)."""
        self._require_fit()
        return self.pca_.mean_.reshape(-1, 3)

    # --- storage ----------------------------------------------------------------------------------
    def to_arrays(self, prefix: str = "prep_") -> dict[str, np.ndarray]:
        self._require_fit()
        return {
            f"{prefix}config": np.array([self.variance, self.identity_tol,
                                         -1 if self.max_components is None else self.max_components]),
            f"{prefix}scale_mode": np.array(self.scale),
            f"{prefix}reference": np.array(self.reference_),
            f"{prefix}rigid": np.array(self.rigid_),
            f"{prefix}ref_shape": self.ref_shape_,
            f"{prefix}performers": np.array(self.performers_),
            f"{prefix}offsets": self.offsets_,
            f"{prefix}pca_mean": self.pca_.mean_,
            f"{prefix}pca_components": self.pca_.components_,
            f"{prefix}pca_explained_variance": self.pca_.explained_variance_,
            f"{prefix}pca_explained_variance_ratio": self.pca_.explained_variance_ratio_,
            f"{prefix}stats": np.array([self.align_residual_mm_, self.identity_residual_mm_,
                                        self.identity_iterations_]),
            f"{prefix}markers": np.array(self.markers_),
            # only for takes in head space, so a skull-aligned model's file is as it was
            **({f"{prefix}align": np.array(self.align_), f"{prefix}head_transform": self.head_transform_}
               if self.align_ == "none" else {}),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, Any], prefix: str = "prep_") -> Preprocessor:
        try:
            a = {k[len(prefix):]: np.asarray(arrays[k]) for k in arrays if k.startswith(prefix)}
            names = tuple(str(n) for n in a["markers"].reshape(-1))
            if not names or [n for n in MARKER_NAMES if n in names] != list(names):
                raise ModelFileError(f"stored preprocessor's markers {list(names)[:6]} are not canonical "
                                     "markers in canonical order", field=f"{prefix}markers")
            variance, tol, maxc = (float(v) for v in a["config"])
            self = cls(variance, str(a["reference"]), tuple(str(r) for r in a["rigid"]), str(a["scale_mode"]),
                       tol, None if maxc < 0 else int(maxc))
            self.reference_ = str(a["reference"])
            self.markers_ = names
            self.align_ = str(a["align"]) if "align" in a else "skull"
            if self.align_ not in ALIGN_MODES:
                raise ModelFileError(f"stored alignment {self.align_!r} is not one of {ALIGN_MODES}",
                                     field=f"{prefix}align")
            self.rigid_ = self.rigid
            if self.align_ == "none":
                self.head_transform_ = a["head_transform"].astype(np.float64).reshape(4, 3)
            if not set(self.rigid_) <= set(names):
                raise ModelFileError(f"stored skull markers {list(self.rigid_)} are not among its markers",
                                     field=f"{prefix}rigid")
            self.rigid_idx_ = np.asarray([names.index(n) for n in self.rigid_])
            self.ref_shape_ = a["ref_shape"].astype(np.float64)
            self.performers_ = tuple(str(p) for p in a["performers"])
            self.offsets_ = a["offsets"].astype(np.float64)
            pca = PCA(variance, self.max_components)
            pca.mean_ = a["pca_mean"].astype(np.float64)
            pca.components_ = a["pca_components"].astype(np.float64)
            pca.explained_variance_ = a["pca_explained_variance"].astype(np.float64)
            pca.explained_variance_ratio_ = a["pca_explained_variance_ratio"].astype(np.float64)
            pca.n_components_ = pca.components_.shape[0]
            self.pca_ = pca
            self.n_components_ = pca.n_components_
            self.align_residual_mm_, self.identity_residual_mm_, it = (float(v) for v in a["stats"])
            self.identity_iterations_ = int(it)
        except KeyError as e:
            raise ModelFileError(f"stored preprocessor lacks array {prefix}{e.args[0]}") from e
        if self.offsets_.shape != (len(self.performers_), len(names), 3) or \
                pca.components_.shape[1] != 3 * len(names):
            raise ModelFileError(f"stored preprocessor arrays have inconsistent shapes "
                                 f"(offsets {self.offsets_.shape}, components {pca.components_.shape})")
        return self
