"""Head motion kept: the rigid transform alignment removes, relative to the take's neutral head.

Alignment maps every captured frame into the head frame (``aligned = s R_t x + t_t``). The head's
motion relative to a neutral frame n is then ``H_t = R_n R_tᵀ`` (a rotation in the neutral head's
own axes) and ``u_t = t_n − H_t t_t`` (where the head-frame origin went, mm): a point ``p`` of the
aligned face at frame t sits at ``H_t p + u_t`` in the neutral head's frame. Pure functions of
arrays.

Angles follow the corpus generator and the head frame of ``nsa.prep.headframe`` (x to the
performer's left, y up, z out of the face): ``H = Ry(yaw) Rx(pitch) Rz(roll)``; positive pitch
nods the face down (a laugh throws the head back: negative pitch; a sneeze jerks it forward:
positive), positive yaw turns the face towards the performer's left, positive roll tilts the top
of the head towards the performer's right.
"""

from __future__ import annotations

import numpy as np

from nsa.errors import InputError

#: Columns of a head-pose array (T, 6): three rotations (rad), three translations (mm).
HEAD_POSE_NAMES = ("pitch", "yaw", "roll", "tx", "ty", "tz")
N_HEAD = len(HEAD_POSE_NAMES)
#: The take's first ``NEUTRAL_S`` seconds are its neutral head (the corpus and most captures
#: start at rest before the sound).
NEUTRAL_S = 0.2


def rotation_from_euler(angles: np.ndarray) -> np.ndarray:
    """``(..., 3)`` (pitch, yaw, roll) rad -> ``(..., 3, 3)`` rotations ``Ry(yaw) Rx(pitch) Rz(roll)``."""
    a = np.asarray(angles, dtype=np.float64)
    cp, sp = np.cos(a[..., 0]), np.sin(a[..., 0])
    cy, sy = np.cos(a[..., 1]), np.sin(a[..., 1])
    cr, sr = np.cos(a[..., 2]), np.sin(a[..., 2])
    R = np.empty(a.shape[:-1] + (3, 3))
    R[..., 0, 0] = cy * cr + sy * sp * sr
    R[..., 0, 1] = -cy * sr + sy * sp * cr
    R[..., 0, 2] = sy * cp
    R[..., 1, 0] = cp * sr
    R[..., 1, 1] = cp * cr
    R[..., 1, 2] = -sp
    R[..., 2, 0] = -sy * cr + cy * sp * sr
    R[..., 2, 1] = sy * sr + cy * sp * cr
    R[..., 2, 2] = cy * cp
    return R


def euler_from_rotation(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rotation_from_euler` for ``|pitch| < π/2``: ``(..., 3, 3)`` -> ``(..., 3)``."""
    R = np.asarray(R, dtype=np.float64)
    pitch = np.arcsin(np.clip(-R[..., 1, 2], -1.0, 1.0))
    yaw = np.arctan2(R[..., 0, 2], R[..., 2, 2])
    roll = np.arctan2(R[..., 1, 0], R[..., 1, 1])
    return np.stack([pitch, yaw, roll], axis=-1)


def mean_rotation(R: np.ndarray) -> np.ndarray:
    """The chordal mean of rotations ``(T, 3, 3)``: their average projected back onto SO(3)."""
    U, _, Vt = np.linalg.svd(np.asarray(R).mean(axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def neutral_frames(n_frames: int, fps: float, neutral_s: float = NEUTRAL_S) -> slice:
    """The frames taken as the neutral head: the first ``neutral_s`` seconds (at least one frame)."""
    return slice(0, max(1, min(n_frames, int(round(neutral_s * fps)))))


def head_pose(R: np.ndarray, t: np.ndarray, fps: float, neutral_s: float = NEUTRAL_S) -> np.ndarray:
    """Head pose (T, 6) = (pitch, yaw, roll rad, tx, ty, tz mm) relative to the take's neutral head,
    from the per-frame alignment rotations ``R`` (T, 3, 3) and translations ``t`` (T, 3)
    (``nsa.prep.align.Similarity``: aligned = s R x + t)."""
    R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3) or t.shape != (len(R), 3):
        raise InputError(f"expected R (T, 3, 3) and t (T, 3), got {R.shape} and {t.shape}", field="pose")
    if len(R) == 0:
        return np.empty((0, N_HEAD))
    n = neutral_frames(len(R), fps, neutral_s)
    Rn, tn = mean_rotation(R[n]), t[n].mean(axis=0)
    H = np.einsum("ij,tkj->tik", Rn, R)  # R_n R_tᵀ
    u = tn[None] - np.einsum("tij,tj->ti", H, t)
    return np.concatenate([euler_from_rotation(H), u], axis=1)


def apply_head_pose(markers: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Put head motion back: head-frame markers (T, M, 3) moved by ``pose`` (T, 6), in the neutral
    head's frame (the inverse of what alignment removed, up to the take's placement)."""
    pose = np.asarray(pose, dtype=np.float64)
    H = rotation_from_euler(pose[:, :3])
    return np.einsum("tij,tmj->tmi", H, np.asarray(markers, dtype=np.float64)) + pose[:, None, 3:]


def rotation_to_pivot(pose: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """Translations (T, 3) left after explaining ``pose`` (T, 6) by its rotation about ``pivot``
    (3,) mm: what a neck of three rotary joints meeting at ``pivot`` cannot reproduce."""
    pose = np.asarray(pose, dtype=np.float64)
    H = rotation_from_euler(pose[:, :3])
    c = np.asarray(pivot, dtype=np.float64)
    return pose[:, 3:] - (c[None] - np.einsum("tij,j->ti", H, c))
