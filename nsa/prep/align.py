"""Head pose out: Umeyama (1991) least-squares similarity transforms, one per frame.

Pure functions of arrays. Convention: ``dst ≈ scale * R @ src + t`` for every point, and the
residual is the RMS distance (mm) between ``dst`` and the transformed ``src``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nsa.errors import InputError


@dataclass(frozen=True)
class Similarity:
    """Per-frame similarity transforms: scale (T,), R (T, 3, 3), t (T, 3), residual_mm (T,)."""

    scale: np.ndarray
    R: np.ndarray
    t: np.ndarray
    residual_mm: np.ndarray


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares ``(scale, R, t)`` with ``dst ≈ scale * R @ src + t``; ``src``, ``dst`` (N, 3)."""
    s, R, t = umeyama_batch(np.asarray(src)[None], np.asarray(dst), with_scale=with_scale)
    return float(s[0]), R[0], t[0]


def umeyama_batch(src: np.ndarray, dst: np.ndarray,
                  with_scale: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised Umeyama: ``src`` (T, N, 3) onto ``dst`` (N, 3) or (T, N, 3).

    Returns scale (T,), R (T, 3, 3) proper rotations (det +1, reflections excluded as in
    Umeyama's eq. 39), t (T, 3).
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.broadcast_to(np.asarray(dst, dtype=np.float64), src.shape)
    if src.ndim != 3 or src.shape[-1] != 3 or src.shape[1] < 3:
        raise InputError(f"expected (T, N>=3, 3) points, got {src.shape}", field="points")
    if not (np.isfinite(src).all() and np.isfinite(dst).all()):
        raise InputError("alignment points contain NaN or inf; fill gaps first", field="points")
    mu_s, mu_d = src.mean(axis=1), dst.mean(axis=1)
    xs, xd = src - mu_s[:, None], dst - mu_d[:, None]
    n = src.shape[1]
    cov = np.einsum("tni,tnj->tij", xd, xs) / n
    U, D, Vt = np.linalg.svd(cov)
    S = np.ones((src.shape[0], 3))
    S[np.linalg.det(U) * np.linalg.det(Vt) < 0, 2] = -1.0
    R = np.einsum("tij,tj,tjk->tik", U, S, Vt)
    var_s = (xs ** 2).sum(axis=(1, 2)) / n
    if np.any(var_s <= 0):
        raise InputError("alignment points are all at one place in some frame", field="points")
    scale = (D * S).sum(axis=1) / var_s if with_scale else np.ones(src.shape[0])
    t = mu_d - scale[:, None] * np.einsum("tij,tj->ti", R, mu_s)
    return scale, R, t


def apply_similarity(points: np.ndarray, scale: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``scale * R @ p + t`` for (T, M, 3) points with per-frame transforms."""
    return np.asarray(scale)[:, None, None] * np.einsum("tij,tmj->tmi", R, points) + np.asarray(t)[:, None]


def residual_rms(src: np.ndarray, dst: np.ndarray, scale: np.ndarray, R: np.ndarray,
                 t: np.ndarray) -> np.ndarray:
    """Per-frame RMS point distance (mm) after mapping ``src`` (T, N, 3) onto ``dst``."""
    moved = apply_similarity(src, scale, R, t)
    return np.sqrt(((moved - dst) ** 2).sum(axis=2).mean(axis=1))


def align_to_reference(markers: np.ndarray, reference: np.ndarray, rigid: list[int],
                       scale: str = "take") -> tuple[np.ndarray, Similarity]:
    """Align every frame of ``markers`` (T, M, 3) to ``reference`` (R, 3) on the ``rigid`` markers.

    ``scale``: ``"frame"`` fits a scale per frame (the plain similarity transform); ``"take"``
    uses the median of those scales for the whole take, since a head does not change size within
    a take and a per-frame scale from a handful of skull markers turns capture noise into
    expression-sized jitter at the jaw; ``"none"`` fits a rigid transform.
    """
    if scale not in ("frame", "take", "none"):
        raise InputError(f"scale must be 'frame', 'take' or 'none', got {scale!r}", field="scale")
    src = markers[:, rigid]
    s, R, t = umeyama_batch(src, reference, with_scale=scale != "none")
    if scale == "take":
        s = np.full_like(s, np.median(s))
        t = reference.mean(axis=0)[None] - s[:, None] * np.einsum("tij,tj->ti", R, src.mean(axis=1))
    res = residual_rms(src, np.broadcast_to(reference, src.shape), s, R, t)
    return apply_similarity(markers, s, R, t), Similarity(s, R, t, res)


def procrustes_mean(shapes: np.ndarray, iterations: int = 5, tol: float = 1e-9) -> np.ndarray:
    """Generalised Procrustes mean of (T, N, 3) shapes under rigid motion (no scale), in the pose
    of the first frame's best fit, so the mean keeps the capture's own axes."""
    ref = shapes[0]
    for _ in range(iterations):
        s, R, t = umeyama_batch(shapes, ref, with_scale=False)
        new = apply_similarity(shapes, s, R, t).mean(axis=0)
        done = np.sqrt(((new - ref) ** 2).sum(axis=1).mean()) < tol
        ref = new
        if done:
            break
    return ref


def head_motion_spread(markers: np.ndarray, rigid: list[int]) -> float:
    """RMS distance (mm) of the rigid markers from their per-take mean position: how much the
    skull moves in these coordinates (large before alignment, near the noise floor after)."""
    pts = markers[:, rigid]
    return float(np.sqrt(((pts - pts.mean(axis=0)) ** 2).sum(axis=2).mean()))
