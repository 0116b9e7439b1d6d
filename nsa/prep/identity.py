"""Identity out: shift each performer's frames so their mean face is the reference performer's."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np


def identity_offsets(frames: Mapping[str, np.ndarray], reference: str, tol: float = 1e-6,
                     max_iter: int = 10) -> tuple[dict[str, np.ndarray], int]:
    """Offsets (M, 3) per performer, ``frames[p]`` being that performer's aligned (T, M, 3) frames.

    The paper's loop: shift by (reference mean - performer mean) and repeat until the largest
    remaining mean difference is below ``tol`` mm. A pure shift is exact after one pass, so the
    returned iteration count is 1 whenever the arithmetic is well behaved; the loop is kept to
    check that, not because more passes help.
    """
    if reference not in frames:
        raise KeyError(f"reference performer {reference!r} not among {sorted(frames)}")
    target = frames[reference].mean(axis=0)
    offsets = {p: np.zeros_like(target) for p in frames}
    means = {p: x.mean(axis=0) for p, x in frames.items()}
    for it in range(1, max_iter + 1):
        for p in frames:
            offsets[p] = offsets[p] + (target - (means[p] + offsets[p]))
        if identity_residual(frames, offsets, reference) < tol:
            return offsets, it
    raise ArithmeticError(f"identity normalisation did not reach {tol} mm in {max_iter} passes")


def identity_residual(frames: Mapping[str, np.ndarray], offsets: Mapping[str, np.ndarray],
                      reference: str) -> float:
    """Largest |reference mean - normalised performer mean| over performers, markers, axes (mm)."""
    target = frames[reference].mean(axis=0)
    return max(float(np.abs(target - (x + offsets[p]).mean(axis=0)).max()) for p, x in frames.items())

