"""Markers -> servo angles: a spatial RBF warp into the rig's marker space, then an RBF map.

Two stages, both ``scipy.interpolate.RBFInterpolator``:

1. **Warp** (Lorenzo et al. 2003): an interpolating thin-plate spline from the performer's
   neutral markers to the rig's neutral marker sites, applied to every frame. Its affine part
   absorbs a different axis convention and face size; the rest bends the performer's proportions
   onto the rig's.
2. **Map**: rig-space marker displacements (weighted per marker, projected on the principal
   directions the rig can move in) -> joint angles of the servos that move the face, fitted on
   sampled rig poses (forward kinematics); kernel, smoothing and neighbours chosen by validation
   on held-out poses with marker noise added, because a performer's markers never lie exactly on
   the rig's manifold.

Markers the rig cannot move (on the skull, or a servo it lacks) get weight 0; with performer
frames, markers whose motion the rig cannot reproduce are down-weighted and reported.

A performer's capture may hold a reduced marker set (``fit(markers=...)``: a subset of the canonical
30, with three skull markers not on one line): the map is fitted on the rig's sites of those markers
only, and a servo that moves none of them is held at neutral (named once in a warning and in
``servos_without_markers``): no marker of the capture could say where it should be. The module
is pure: forward kinematics comes in as arrays (samples) or a callable ``fk(q) -> (30, 3) mm``
(see ``sim.rig``), never as a simulator.

Neck: neck servos do not move head-frame markers, so the map leaves them out. Source markers
that carry head motion (synthesis with ``[synth.plus] head``, ``nsa.hmm.synth.Frames.posed``)
have their skull markers (``RIGID_MARKERS``) fitted rigidly onto the source neutral's, frame by
frame: the face is mapped from the de-posed markers and the fitted rotation drives the neck
servos (``nsa.motion.neck``; its angles are the rig's neck joints, checked against the MuJoCo
rig). Aligned markers (no head motion) fit the identity and leave the neck at neutral.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import RBFInterpolator
from scipy.optimize import least_squares

from nsa.errors import InputError, ModelFileError
from nsa.io.arrayfile import load_arrays, save_arrays
from nsa.markers import MARKER_NAMES, N_MARKERS, indices, missing_and_extra
from nsa.motion.neck import with_neck
from nsa.prep.align import apply_similarity, umeyama_batch
from nsa.prep.headpose import euler_from_rotation
from nsa.prep.pca import PCA

FORMAT = "nsa-retarget"
FORMAT_VERSION = 2  # 1 was an .npz + .json pair
_HYPER = ("kernels", "smoothings", "neighbors", "val_fraction", "val_noise_mm", "min_mobility_mm",
          "variances", "follow_ratio", "residual_scale_mm", "reweight_steps", "seed")
# Scale-free kernels only (no shape parameter to search), each with an affine polynomial part;
# quintic is left out because it needs a quadratic part, too many terms in the PCA space.
KERNELS = ("thin_plate_spline", "cubic", "linear")

FK = Callable[[np.ndarray], np.ndarray]

log = logging.getLogger(__name__)


def fit_warp(source_neutral: np.ndarray, target_neutral: np.ndarray) -> RBFInterpolator:
    """The Lorenzo warp: an interpolating thin-plate spline (with its affine part) source -> target."""
    n = len(np.asarray(target_neutral))  # the canonical 30, or a reduced set's markers
    names = MARKER_NAMES if n == N_MARKERS else tuple(f"marker {i}" for i in range(n))
    src = _check_markers(source_neutral, "source_neutral", single=True, names=names)
    dst = _check_markers(target_neutral, "target_neutral", single=True, names=names)
    return RBFInterpolator(src, dst, kernel="thin_plate_spline", degree=1)


def estimate_neutral(frames: np.ndarray) -> np.ndarray:
    """A performer's neutral face from aligned frames (T, M, 3): the per-marker median.

    Expressions are brief next to rest, so the median sits near rest; a take that never rests
    (a whole-take yawn) biases it, and the performer's captured neutral is better when known.
    """
    a = np.asarray(frames, dtype=np.float64)
    return np.median(_check_markers(a, "frames", names=MARKER_NAMES if a.ndim != 3 or a.shape[1] == N_MARKERS
                                    else tuple(f"marker {i}" for i in range(a.shape[1]))), axis=0)


def _check_markers(x: Any, field: str, single: bool = False,
                   names: Sequence[str] = MARKER_NAMES) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    n = len(names)
    ok = a.shape == (n, 3) if single else a.ndim == 3 and a.shape[1:] == (n, 3)
    if not ok:
        want = f"({n}, 3)" if single else f"(T, {n}, 3)"
        raise InputError(f"expected markers of shape {want} in mm, got {a.shape}", field=field)
    if not np.isfinite(a).all():
        bad = sorted({names[j] for j in np.argwhere(~np.isfinite(a))[:, -2]})
        raise InputError(f"non-finite values in markers {', '.join(bad)}", field=field)
    return a


#: A servo drives the markers it moves by at least this share of its largest marker's motion.
DRIVE_SHARE = 0.1


def driving_markers(q: np.ndarray, disp: np.ndarray, share: float = DRIVE_SHARE) -> list[set[int]]:
    """Per servo, the markers it drives: from sampled poses ``q`` (N, n) and their site
    displacements ``disp`` (N, M, 3), the joint least-squares slope of every site on all servos
    at once (one servo's marginal slope also picks up the chance correlation of the others'
    motion), over the servo's sampled range; a marker moved by at least ``share`` of the servo's
    largest is driven. A servo that is not sampled, or moves nothing, drives none."""
    qc = q - q.mean(axis=0)
    moving = np.flatnonzero(qc.std(axis=0) > 1e-9)
    out: list[set[int]] = [set() for _ in range(q.shape[1])]
    if not moving.size:
        return out
    B = np.linalg.lstsq(qc[:, moving], disp.reshape(len(q), -1) - disp.reshape(len(q), -1).mean(0), rcond=None)[0]
    for k, j in enumerate(moving):
        mm = np.abs(B[k]).reshape(-1, 3).max(axis=1) * float(np.ptp(q[:, j]))
        if mm.max() > 1e-6:
            out[j] = set(np.flatnonzero(mm >= share * mm.max()).tolist())
    return out



def _pose_markers(names: Sequence[str]) -> list[int]:
    """Where in ``names`` the skull markers a head pose is fitted on are: the ones alignment fits on
    (three or more not on one line, ``nsa.prep.pipeline.skull_markers``), else none."""
    from nsa.prep.pipeline import skull_markers

    try:
        return [list(names).index(n) for n in skull_markers(names)]
    except InputError:
        return []

class Retarget:
    """Fitted map from a performer's aligned head-frame markers (mm) to servo angles (rad).

    Hyper-parameters are in ``__init__``; ``fit`` returns ``self``; fitted attributes end in ``_``.
    """

    def __init__(self, kernels: Sequence[str] = KERNELS, smoothings: Sequence[float] = (0.0, 100.0),
                 neighbors: Sequence[int | None] = (None, 128), variances: Sequence[float] = (0.999, 0.9999, 0.99999),
                 val_fraction: float = 0.2, val_noise_mm: float = 0.3, min_mobility_mm: float = 0.5,
                 follow_ratio: float = 0.5, residual_scale_mm: float = 1.0, reweight_steps: int = 4,
                 seed: int = 0):
        self.kernels = tuple(kernels)
        self.smoothings = tuple(float(s) for s in smoothings)
        self.neighbors = tuple(neighbors)
        self.val_fraction = val_fraction
        self.val_noise_mm = val_noise_mm
        self.min_mobility_mm = min_mobility_mm
        self.variances = tuple(float(v) for v in variances)
        self.follow_ratio = follow_ratio
        self.residual_scale_mm = residual_scale_mm
        self.reweight_steps = reweight_steps
        self.seed = seed

    # --- fitting ------------------------------------------------------------------------------
    def fit(self, servo_names: Sequence[str], limits: np.ndarray, neutral_q: np.ndarray,
            rig_neutral: np.ndarray, q_samples: np.ndarray, site_samples: np.ndarray, *,
            source_neutral: np.ndarray | None = None, source_frames: np.ndarray | None = None,
            fk: FK | None = None, markers: Sequence[str] = MARKER_NAMES) -> "Retarget":
        """Fit on sampled rig poses ``q_samples (N, n)`` with their sites ``site_samples (N, 30, 3)`` mm.

        ``markers``: the performer's markers (default the canonical 30; a reduced set in canonical
        order, with three skull markers not on one line, or with fewer (none, or a forehead marker
        or two): a head-space capture's, ``align = "none"``, whose head pose is not known and leaves
        the neck at neutral). ``source_neutral`` (M, 3): the
        performer's neutral face on them (default: already in rig space). ``source_frames``
        (T, M, 3) with ``fk``: performer motion used to find and down-weight the markers the rig
        cannot follow (reported by ``marker_report()``).
        """
        self._check_hyper()
        self.markers_ = tuple(markers)
        order = [n for n in MARKER_NAMES if n in self.markers_]
        if order != list(self.markers_) or not self.markers_:
            raise InputError(f"expected canonical marker names in canonical order, got {list(self.markers_)[:6]}",
                             field="markers")
        keep = indices(self.markers_)
        if source_frames is not None and fk is None:
            raise InputError("source_frames need fk to measure what the rig follows", field="fk")
        names = tuple(servo_names)
        n = len(names)
        lim = np.asarray(limits, dtype=np.float64)
        q0 = np.asarray(neutral_q, dtype=np.float64)
        q = np.asarray(q_samples, dtype=np.float64)
        if lim.shape != (n, 2) or not np.all(lim[:, 0] < lim[:, 1]):
            raise InputError(f"expected ({n}, 2) limits with min < max, got {lim.shape}", field="limits")
        if q0.shape != (n,):
            raise InputError(f"expected ({n},) neutral angles, got {q0.shape}", field="neutral_q")
        if q.ndim != 2 or q.shape[1] != n:
            raise InputError(f"expected (N, {n}) joint samples, got {q.shape}", field="q_samples")
        all_sites = _check_markers(site_samples, "site_samples")
        sites = all_sites[:, keep]
        if len(sites) != len(q):
            raise InputError(f"{len(sites)} site samples for {len(q)} joint samples", field="site_samples")
        if len(q) < 50:
            raise InputError(f"need at least 50 sampled poses, got {len(q)}", field="q_samples")
        self.servo_names_ = names
        self.limits_ = lim
        self.neutral_q_ = q0
        all_neutral = _check_markers(rig_neutral, "rig_neutral", single=True)
        self.rig_neutral_ = all_neutral[keep]
        self.source_neutral_ = (self.rig_neutral_.copy() if source_neutral is None
                                else _check_markers(source_neutral, "source_neutral", single=True, names=self.markers_))
        self.warp_ = fit_warp(self.source_neutral_, self.rig_neutral_)

        disp = sites - self.rig_neutral_
        self.mobility_mm_ = np.sqrt((disp ** 2).sum(axis=2).mean(axis=0))
        dq = q.std(axis=0)
        self.active_ = dq > 1e-9
        # A servo whose motion moves no marker (the neck, in the head frame) is not observable.
        self.servos_without_markers_: tuple[str, ...] = ()
        for j in np.flatnonzero(self.active_):
            if self._moves_nothing(q, disp, j):
                self.active_[j] = False
        if len(keep) < N_MARKERS:
            for j, drives in enumerate(driving_markers(q, all_sites - all_neutral)):
                if self.active_[j] and drives and not drives & set(keep):
                    self.active_[j] = False
                    self.servos_without_markers_ += (names[j],)
        if self.servos_without_markers_:
            log.warning("servos %s move none of the capture's %d markers: they are held at neutral",
                        ", ".join(self.servos_without_markers_), len(keep))
        self.weights_ = (self.mobility_mm_ >= self.min_mobility_mm).astype(np.float64)
        self._q_samples, self._disp_samples = q, disp
        self._fit_map(select=True)

        self.residual_mm_ = np.full(len(keep), np.nan)
        self.motion_mm_ = np.full(len(keep), np.nan)
        self.follow_scale_mm_ = np.asarray(np.nan)
        if source_frames is not None:
            assert fk is not None
            full_fk = fk
            self._down_weight(_check_markers(source_frames, "source_frames", names=self.markers_),
                              fk if len(keep) == N_MARKERS else (lambda qq: full_fk(qq)[keep]))
        del self._q_samples, self._disp_samples
        return self

    @staticmethod
    def _moves_nothing(q: np.ndarray, disp: np.ndarray, j: int) -> bool:
        # Least-squares slope of every site coordinate on servo j: under 1 um/rad is no motion.
        qc = q[:, j] - q[:, j].mean()
        slope = (qc @ disp.reshape(len(q), -1)) / (qc @ qc)
        return float(np.abs(slope).max()) < 1e-3

    def _check_hyper(self) -> None:
        bad = [k for k in self.kernels if k not in KERNELS]
        if bad or not self.kernels:
            raise InputError(f"kernels must be among {KERNELS}, got {self.kernels}", field="kernels")
        if not 0 < self.val_fraction < 0.5:
            raise InputError(f"expected 0 < val_fraction < 0.5, got {self.val_fraction}", field="val_fraction")
        if any(s < 0 for s in self.smoothings) or not self.smoothings:
            raise InputError(f"smoothings must be >= 0, got {self.smoothings}", field="smoothings")

    def _features_from_disp(self, disp: np.ndarray) -> np.ndarray:
        flat = (disp * self.weights_[None, :, None]).reshape(len(disp), -1)
        return (flat - self.pca_mean_) @ self.pca_basis_

    def _fit_pca(self, disp: np.ndarray, variance: float, cache: dict[str, PCA] | None = None) -> None:
        # The rig moves its markers on a low-dimensional manifold: projecting on its principal
        # directions drops the parts of a performer's motion the rig cannot make at all, and
        # keeps the RBF's affine part well posed. ``cache`` reuses one eigendecomposition.
        if cache is None or "pca" not in cache:
            pca = PCA().fit((disp * self.weights_[None, :, None]).reshape(len(disp), -1))
            if cache is not None:
                cache["pca"] = pca
        else:
            pca = cache["pca"]
        pca = pca.with_variance(variance)
        self.pca_mean_ = pca.mean_
        self.pca_basis_ = pca.components_.T
        self.variance_kept_ = variance

    def _fit_map(self, select: bool) -> None:
        q, disp = self._q_samples, self._disp_samples
        y = q[:, self.active_]
        if select:
            self._select(q, disp, y)
        else:
            self._fit_pca(disp, self.variance_kept_)
        self._x_train = self._features_from_disp(disp)
        self._y_train = y
        self._build_rbf()

    def _select(self, q: np.ndarray, disp: np.ndarray, y: np.ndarray) -> None:
        """Grid over PCA variance x kernel x smoothing (all neighbours), then neighbours for the best."""
        rng = np.random.default_rng(self.seed)
        perm = rng.permutation(len(q))
        n_val = max(10, int(round(self.val_fraction * len(q))))
        val, tr = perm[:n_val], perm[n_val:]
        noisy = disp[val] + rng.normal(scale=self.val_noise_mm, size=disp[val].shape)
        lo, hi = self.limits_[self.active_, 0], self.limits_[self.active_, 1]

        pca_cache: dict[str, PCA] = {}

        def trial(variance: float, kernel: str, smoothing: float, nb: int | None) -> dict[str, Any]:
            self._fit_pca(disp[tr], variance, pca_cache)
            rbf = RBFInterpolator(self._features_from_disp(disp[tr]), y[tr], kernel=kernel,
                                  smoothing=smoothing, neighbors=nb, degree=1)
            err_noisy = np.clip(rbf(self._features_from_disp(noisy)), lo, hi) - y[val]
            err_clean = np.clip(rbf(self._features_from_disp(disp[val])), lo, hi) - y[val]
            return {"variance_kept": variance, "pca_dims": int(self.pca_basis_.shape[1]), "kernel": kernel,
                    "smoothing": smoothing, "neighbors": nb,
                    "rms_noisy_rad": float(np.sqrt((err_noisy ** 2).mean())),
                    "rms_clean_rad": float(np.sqrt((err_clean ** 2).mean())), "_abs": np.abs(err_clean)}

        grid = [trial(v, k, sm, None) for v in self.variances for k in self.kernels for sm in self.smoothings]
        best = min(grid, key=lambda g: g["rms_noisy_rad"])
        grid += [trial(best["variance_kept"], best["kernel"], best["smoothing"], nb)
                 for nb in self.neighbors if nb is not None and nb < len(tr)]
        best = min(grid, key=lambda g: g["rms_noisy_rad"])
        abs_err = best["_abs"]
        self.selection_ = [{k: v for k, v in g.items() if k != "_abs"} for g in grid]
        self.kernel_, self.smoothing_, self.neighbors_ = best["kernel"], best["smoothing"], best["neighbors"]
        self._fit_pca(disp, best["variance_kept"])
        active_names = [nm for nm, a in zip(self.servo_names_, self.active_) if a]
        self.validation_ = {
            "n_train": int(len(tr)), "n_val": int(len(val)), "noise_mm": self.val_noise_mm,
            "rms_noisy_rad": best["rms_noisy_rad"],
            "median_rad": float(np.median(abs_err)), "p95_rad": float(np.percentile(abs_err, 95)),
            "per_servo": {nm: {"median_rad": float(np.median(abs_err[:, i])),
                               "p95_rad": float(np.percentile(abs_err[:, i], 95))}
                          for i, nm in enumerate(active_names)},
        }

    def _build_rbf(self) -> None:
        self._rbf = RBFInterpolator(self._x_train, self._y_train, kernel=self.kernel_,
                                    smoothing=self.smoothing_, neighbors=self.neighbors_, degree=1)

    def _down_weight(self, frames: np.ndarray, fk: FK) -> None:
        """Down-weight markers whose performer motion the rig cannot reproduce (iteratively
        reweighted: a miss first spreads over the markers a servo moves, and the reweighting
        leaves it on the marker that caused it), refitting the map each time."""
        rig = self.warp(frames)
        motion = np.sqrt(((rig - self.rig_neutral_) ** 2).sum(axis=2).mean(axis=0))
        base = self.weights_.copy()
        for _ in range(self.reweight_steps):
            achieved = np.stack([fk(qq) for qq in self.markers_to_servos(rig, space="rig")])
            resid = np.sqrt(((achieved - rig) ** 2).sum(axis=2).mean(axis=0))
            # Cauchy weights on a scale of twice the typical miss (at least residual_scale_mm):
            # a marker missed like the others keeps most of its weight, one missed by several
            # times more stops pulling the projection (and the servos) its way.
            scale = max(self.residual_scale_mm, 2.0 * float(np.median(resid[base > 0])))
            self.weights_ = base / (1.0 + (resid / scale) ** 2)
            self._fit_map(select=False)
        achieved = np.stack([fk(qq) for qq in self.markers_to_servos(rig, space="rig")])
        self.residual_mm_ = np.sqrt(((achieved - rig) ** 2).sum(axis=2).mean(axis=0))
        self.motion_mm_ = motion
        self.follow_scale_mm_ = np.asarray(max(self.residual_scale_mm,
                                               2.0 * float(np.median(self.residual_mm_[base > 0]))))

    # --- applying -----------------------------------------------------------------------------
    def warp(self, markers: np.ndarray) -> np.ndarray:
        """Performer-space markers (T, 30, 3) or (30, 3) mm -> rig marker space, same shape."""
        self._check_fitted()
        a = np.asarray(markers, dtype=np.float64)
        single = a.ndim == 2
        a = _check_markers(a[None] if single else a, "markers", names=self.markers_)
        out = self.warp_(a.reshape(-1, 3)).reshape(a.shape)
        return out[0] if single else out

    def markers_to_servos(self, markers: np.ndarray, *, space: str = "source") -> np.ndarray:
        """Servo angles (T, n) rad (or (n,) for one frame), clipped to the limits, in ``servo_names`` order.

        ``space="source"``: performer's aligned head-frame markers (warped first); ``"rig"``: rig space.
        """
        self._check_fitted()
        if space not in ("source", "rig"):
            raise InputError(f"expected 'source' or 'rig', got {space!r}", field="space")
        a = np.asarray(markers, dtype=np.float64)
        single = a.ndim == 2
        a = _check_markers(a[None] if single else a, "markers", names=self.markers_)
        head = None
        if space == "source":
            a, head = self.head_pose(a)
            a = self.warp_(a.reshape(-1, 3)).reshape(a.shape)
        out = np.repeat(self.neutral_q_[None], len(a), axis=0)
        out[:, self.active_] = self._rbf(self._features_from_disp(a - self.rig_neutral_))
        if head is not None:
            out = with_neck(out, self.servo_names_, head, self.limits_, self.neutral_q_)
        np.clip(out, self.limits_[:, 0], self.limits_[:, 1], out=out)
        return out[0] if single else out

    def head_pose(self, markers: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Source markers (T, 30, 3) -> (the markers with head motion taken out, head angles
        (T, 3) pitch/yaw/roll rad relative to the source neutral), by a rigid fit of the skull
        markers onto the source neutral's. Without skull markers (a head-space capture) there is
        no pose to take out: the markers as they are, angles 0. So it is with one or two skull
        markers, or three on one line: alignment cannot fit on those, so such a set trained only as
        a head-space capture (``align = "none"``, e.g. a head-mounted rig with a forehead marker)."""
        skull = _pose_markers(self.markers_)
        if not skull:
            return markers, np.zeros((len(markers), 3))
        s, R, t = umeyama_batch(markers[:, skull], self.source_neutral_[skull], with_scale=False)
        return apply_similarity(markers, s, R, t), euler_from_rotation(np.transpose(R, (0, 2, 1)))

    def refine(self, markers: np.ndarray, fk: FK, *, steps: int = 3, space: str = "source") -> np.ndarray:
        """The RBF answer polished by a few bounded least-squares steps through ``fk`` (offline use)."""
        a = np.asarray(markers, dtype=np.float64)
        single = a.ndim == 2
        a = _check_markers(a[None] if single else a, "markers", names=self.markers_)
        rig = self.warp(a) if space == "source" else a
        if len(self.markers_) < N_MARKERS:
            keep, full_fk = indices(self.markers_), fk
            fk = lambda qq: full_fk(qq)[keep]  # noqa: E731 (the rig's FK gives all 30 sites)
        q = self.markers_to_servos(rig, space="rig")
        act = np.flatnonzero(self.active_)
        lo, hi = self.limits_[act, 0], self.limits_[act, 1]
        w = self.weights_[:, None]
        for t in range(len(q)):
            base = q[t].copy()

            def resid(x: np.ndarray, t: int = t, base: np.ndarray = base) -> np.ndarray:
                base[act] = x
                return ((fk(base) - rig[t]) * w).ravel()

            x0 = np.clip(q[t, act], lo + 1e-9, hi - 1e-9)
            q[t, act] = least_squares(resid, x0, bounds=(lo, hi), max_nfev=steps * (len(act) + 1) + 1,
                                      diff_step=1e-4).x
        return q[0] if single else q

    def check_markers(self, names: Sequence[str], what: str = "the model") -> None:
        """An InputError naming the difference when ``what`` gives other markers than this map reads."""
        self._check_fitted()
        if tuple(names) != self.markers_:
            missing, extra = missing_and_extra(names, self.markers_)
            raise InputError(f"the retarget reads {len(self.markers_)} markers but {what} gives {len(names)} "
                             f"(lacking {missing}, extra {extra}); fit a retarget on its markers "
                             "(nsa retarget fit --markers FILE)", field="markers")

    def with_source(self, source_neutral: np.ndarray) -> "Retarget":
        """A copy whose warp starts from another performer's neutral face (the map is shared)."""
        self._check_fitted()
        other = object.__new__(Retarget)
        other.__dict__.update(self.__dict__)
        other.source_neutral_ = _check_markers(source_neutral, "source_neutral", single=True, names=self.markers_)
        other.warp_ = fit_warp(other.source_neutral_, self.rig_neutral_)
        return other

    @property
    def servo_names(self) -> tuple[str, ...]:
        self._check_fitted()
        return self.servo_names_

    def marker_report(self) -> list[dict[str, Any]]:
        """Per marker: weight, how far the rig moves it, and (with performer frames) how well it follows."""
        self._check_fitted()
        rows = []
        for i, name in enumerate(self.markers_):
            follows = None
            if np.isfinite(self.residual_mm_[i]):
                # Followed: missed by no more than the typical miss, and by under follow_ratio
                # of how far the performer moves it.
                r = self.residual_mm_[i]
                follows = bool(self.weights_[i] > 0 and r <= float(self.follow_scale_mm_)
                               and r <= self.follow_ratio * max(self.motion_mm_[i], 1e-6))
            rows.append({"marker": name, "weight": float(self.weights_[i]),
                         "rig_mobility_mm": float(self.mobility_mm_[i]),
                         "residual_mm": _opt(self.residual_mm_[i]), "motion_mm": _opt(self.motion_mm_[i]),
                         "follows": follows})
        return rows

    def summary(self) -> dict[str, Any]:
        self._check_fitted()
        rows = self.marker_report()
        return {"servo_names": list(self.servo_names_),
                "active_servos": [n for n, a in zip(self.servo_names_, self.active_) if a],
                "kernel": self.kernel_, "smoothing": self.smoothing_, "neighbors": self.neighbors_,
                "variance_kept": self.variance_kept_, "pca_dims": int(self.pca_basis_.shape[1]),
                "n_samples": int(len(self._x_train)),
                "validation": self.validation_, "selection": self.selection_,
                "markers_rig_cannot_move": [r["marker"] for r in rows if r["weight"] == 0],
                "markers_followed": [r["marker"] for r in rows if r["follows"]],
                "markers_not_followed": [r["marker"] for r in rows if r["follows"] is False],
                "markers": rows}

    def _check_fitted(self) -> None:
        if not hasattr(self, "_rbf"):
            raise InputError("this Retarget is not fitted; call fit() or Retarget.load()", field="retarget")

    # --- files --------------------------------------------------------------------------------
    _ARRAYS = ("limits_", "neutral_q_", "rig_neutral_", "source_neutral_", "mobility_mm_", "active_",
               "weights_", "residual_mm_", "motion_mm_", "follow_scale_mm_", "pca_mean_", "pca_basis_",
               "_x_train", "_y_train")

    def save(self, path: str | Path) -> Path:
        """Write one ``.npz`` arrayfile (``nsa.io.arrayfile``, kind ``nsa-retarget``) atomically:
        ``path``, with ``.npz`` added when it has no such suffix. Returns the file written."""
        self._check_fitted()
        file = _file(path)
        arrays = {k.strip("_"): np.asarray(getattr(self, k)) for k in self._ARRAYS}
        meta = {"hyper": {k: getattr(self, k) for k in _HYPER},
                **{k: v for k, v in self.summary().items() if k != "markers"},
                "markers": self.marker_report()}
        if len(self.markers_) < N_MARKERS:  # a reduced set (files of the canonical 30 stay as they were)
            meta["marker_names"] = list(self.markers_)
            meta["servos_without_markers"] = list(self.servos_without_markers_)
        return save_arrays(file, FORMAT, FORMAT_VERSION, arrays, meta, compress=False)

    @classmethod
    def load(cls, path: str | Path) -> "Retarget":
        """Read a retarget written by ``save``; a missing, damaged or tampered file, or one of
        another kind or version, is a ModelFileError naming it."""
        file = _file(path)
        meta, arrays = load_arrays(file, FORMAT, FORMAT_VERSION, what="retarget file",
                                   required=[k.strip("_") for k in cls._ARRAYS])
        try:
            self = cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in meta["hyper"].items()})
            self.servo_names_ = tuple(meta["servo_names"])
            self.kernel_, self.smoothing_ = meta["kernel"], float(meta["smoothing"])
            self.neighbors_, self.variance_kept_ = meta["neighbors"], float(meta["variance_kept"])
            self.validation_, self.selection_ = meta["validation"], meta["selection"]
            self.markers_ = tuple(str(n) for n in meta.get("marker_names", MARKER_NAMES))
            self.servos_without_markers_ = tuple(meta.get("servos_without_markers", ()))
            if [n for n in MARKER_NAMES if n in self.markers_] != list(self.markers_):
                raise ValueError(f"marker_names {list(self.markers_)[:6]} are not canonical markers in canonical order")
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise ModelFileError(f"missing or malformed metadata ({e})", path=file) from e
        for k in cls._ARRAYS:
            setattr(self, k, arrays[k.strip("_")])
        n = len(self.servo_names_)
        m = len(self.markers_)
        expect = {"limits_": (n, 2), "neutral_q_": (n,), "active_": (n,), "rig_neutral_": (m, 3),
                  "source_neutral_": (m, 3), "weights_": (m,)}
        for k, shape in expect.items():
            if getattr(self, k).shape != shape:
                raise ModelFileError(f"expected shape {shape} for {n} servos, got {getattr(self, k).shape}",
                                     path=file, field=k.strip("_"))
        for k in cls._ARRAYS:  # the report arrays (residual_mm, motion_mm, ...) may hold NaN
            a = getattr(self, k)
            if a.dtype.kind not in "fiub" or (k in _FINITE and not np.isfinite(a).all()):
                raise ModelFileError("expected finite numbers", path=file, field=k.strip("_"))
        for k in ("rig_neutral_", "source_neutral_"):  # a damaged value of 1e265 mm hung fit_warp
            if np.abs(getattr(self, k)).max() > MAX_MM:
                raise ModelFileError(f"marker coordinates beyond {MAX_MM:g} mm", path=file, field=k.strip("_"))
        self.active_ = self.active_.astype(bool)
        # The map is rebuilt from the stored arrays and run once on the neutral face: arrays that
        # do not fit together fail here, in one line, not at the first live frame.
        try:
            self.warp_ = fit_warp(self.source_neutral_, self.rig_neutral_)
            self._build_rbf()
            self.markers_to_servos(self.source_neutral_)
        except (ValueError, TypeError, IndexError, np.linalg.LinAlgError) as e:
            raise ModelFileError(f"stored arrays and settings do not fit together ({e})", path=file) from e
        return self


MAX_MM = 1e5  # no face marker is 100 m from the head frame's origin
# Arrays the map is computed from: NaN or infinity there would reach the servos.
_FINITE = ("limits_", "neutral_q_", "rig_neutral_", "source_neutral_", "weights_", "pca_mean_", "pca_basis_",
           "_x_train", "_y_train")


def _opt(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def _file(path: str | Path) -> Path:
    p = Path(path)
    return p if p.suffix == ".npz" else p.with_name(p.name + ".npz")


def summary_markdown(summary: dict[str, Any]) -> str:
    """``Retarget.summary()`` as Markdown: the chosen map, held-out joint errors, the search."""
    v = summary["validation"]
    lines = [f"Chosen by validation: kernel `{summary['kernel']}`, smoothing {summary['smoothing']:g}, "
             f"neighbours {summary['neighbors'] or 'all'}, {summary['pca_dims']} PCA dimensions "
             f"({summary['variance_kept']} of the variance), fitted on {summary['n_samples']} sampled poses.", "",
             f"Held-out poses ({v['n_val']}; the map scored was fitted on the other {v['n_train']}): "
             f"joint error median "
             f"{v['median_rad']:.5f} rad ({np.degrees(v['median_rad']):.3f} deg), 95th percentile "
             f"{v['p95_rad']:.5f} rad ({np.degrees(v['p95_rad']):.3f} deg); with {v['noise_mm']} mm marker "
             f"noise added, RMS {v['rms_noisy_rad']:.4f} rad.", "",
             "| servo | median (rad) | p95 (rad) |", "|---|---|---|"]
    lines += [f"| {n} | {e['median_rad']:.5f} | {e['p95_rad']:.5f} |" for n, e in v["per_servo"].items()]
    lines += ["", "Servos the markers cannot observe (held at neutral): "
              + (", ".join(n for n in summary["servo_names"] if n not in summary["active_servos"]) or "none") + ".",
              "", "Markers the rig cannot move (weight 0): " + (", ".join(summary["markers_rig_cannot_move"]) or "none")
              + ".", ""]
    if summary.get("selection"):
        lines += ["Validation search (RMS joint error on held-out poses, rad):", "",
                  "| variance | dims | kernel | smoothing | neighbours | with noise | clean |",
                  "|---|---|---|---|---|---|---|"]
        for g in sorted(summary["selection"], key=lambda g: g["rms_noisy_rad"]):
            lines.append(f"| {g['variance_kept']} | {g['pca_dims']} | {g['kernel']} | {g['smoothing']:g} | "
                         f"{g['neighbors'] or 'all'} | {g['rms_noisy_rad']:.5f} | {g['rms_clean_rad']:.5f} |")
        lines.append("")
    return "\n".join(lines)
