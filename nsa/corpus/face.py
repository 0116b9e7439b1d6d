"""Marker kinematics of a synthetic face: a neutral face per performer, action units that
move it, rigid head motion, and what an optical capture system adds (noise, dropouts).

Coordinates are the canonical head frame of nsa.prep.headframe (mm; x to the performer's
left, y up, z out of the face). The forehead and nose markers (nsa.markers.RIGID_MARKERS) never move with
an action unit: they ride on the skull, which is what alignment relies on.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from nsa.markers import MARKER_INDEX, MARKER_NAMES, N_MARKERS
from nsa.prep.headframe import CANONICAL_FACE

if TYPE_CHECKING:
    from nsa.corpus.performer import Performer

AU_NAMES: tuple[str, ...] = (
    "jaw_open", "lip_corner_pull", "lip_corner_depress", "lip_stretch", "upper_lip_raise",
    "lip_round", "cheek_raise", "brow_raise", "brow_lower", "inner_brow_raise", "lid_close",
    "squint", "nose_wrinkle",
)

# Linear action units: displacement (mm) at full activation. "X_" keys apply to X_L with the
# given x and to X_R with x mirrored; the jaw is a rotation (below), not a displacement.
_AU_DISP: dict[str, dict[str, tuple[float, float, float]]] = {
    "lip_corner_pull": {"MC_": (7, 6, -5), "UL_": (2, 2, -1), "LL_": (3, 2.5, -1), "CHK_": (1, 3.5, 1.5),
                        "NL_": (2, 2.5, 1), "LID_LO_": (0, 1, 0)},
    "lip_corner_depress": {"MC_": (1, -6, -1), "LL_": (0.5, -2.5, 0), "NL_": (0, -1, 0)},
    "lip_stretch": {"MC_": (6, -1, -2.5), "UL_": (2, 0, -1), "LL_": (2.5, 0, -1), "JAW_": (0, 0, 0)},
    "upper_lip_raise": {"UL_C": (0, 4.5, 1), "UL_": (0, 4, 1), "NL_": (0, 2.5, 1), "MC_": (0, 1.5, 0)},
    "lip_round": {"MC_": (-6, 0, 3), "UL_C": (0, 0, 5), "UL_": (-2, 0, 4), "LL_C": (0, 0, 5),
                  "LL_": (-2, 0, 4)},
    "cheek_raise": {"CHK_": (0, 4.5, 2), "LID_LO_": (0, 2.5, 0.5), "NL_": (0, 1.5, 0.5), "BR_OUT_": (0, -1, 0)},
    "brow_raise": {"BR_IN_": (0, 7, 1), "BR_MID_": (0, 8, 1), "BR_OUT_": (0, 6, 1), "LID_UP_": (0, 1.5, 0)},
    "brow_lower": {"BR_IN_": (-3, -5, 1), "BR_MID_": (-1.5, -4, 0.5), "BR_OUT_": (0, -2, 0), "LID_UP_": (0, -1, 0)},
    "inner_brow_raise": {"BR_IN_": (0.5, 7, 0.5), "BR_MID_": (0, 3, 0)},
    "lid_close": {"LID_UP_": (0, -10, 1), "LID_LO_": (0, 1.5, 0)},
    "squint": {"LID_LO_": (0, 3.5, 0.5), "LID_UP_": (0, -3, 0), "CHK_": (0, 1, 0)},
    "nose_wrinkle": {"NL_": (-1, 3, 0), "UL_C": (0, 2, 0), "UL_": (0, 2, 0), "BR_IN_": (-1, -2, 0)},
}

# Jaw: rotation about the temporomandibular axis (x axis through JAW_PIVOT) by up to JAW_MAX_RAD,
# with the condyle sliding forward on wide openings; each marker follows with its weight.
JAW_PIVOT = np.array([0.0, 18.0, 8.0])
JAW_MAX_RAD = 0.27
JAW_SLIDE_MM = 12.0
_JAW_WEIGHT = {"CHIN": 1.0, "JAW_L": 1.0, "JAW_R": 1.0, "LL_C": 1.0, "LL_L": 1.0, "LL_R": 1.0,
               "MC_L": 0.45, "MC_R": 0.45, "NL_L": 0.1, "NL_R": 0.1, "UL_C": 0.06, "UL_L": 0.06,
               "UL_R": 0.06, "CHK_L": 0.04, "CHK_R": 0.04}
# Neck pivot for head rotation (behind and below the head centre).
NECK_PIVOT = np.array([0.0, -110.0, -30.0])


def _expand(spec: dict[str, tuple[float, float, float]]) -> np.ndarray:
    d = np.zeros((N_MARKERS, 3))
    for key, (x, y, z) in spec.items():
        if key.endswith("_"):
            d[MARKER_INDEX[key + "L"]] = (x, y, z)
            d[MARKER_INDEX[key + "R"]] = (-x, y, z)
        else:
            d[MARKER_INDEX[key]] = (x, y, z)
    return d


AU_BASE = {name: _expand(spec) for name, spec in _AU_DISP.items()}
JAW_WEIGHTS = np.array([_JAW_WEIGHT.get(n, 0.0) for n in MARKER_NAMES])


class FaceModel:
    """A performer's neutral face and action units, fixed by the performer's traits."""

    def __init__(self, perf: Performer):
        rng = np.random.default_rng(perf.shape_seed)
        scale = perf.head_scale * np.asarray(perf.dims)
        shape = rng.normal(0.0, 1.5, (N_MARKERS, 3))
        shape[[MARKER_INDEX[n] for n in ("FH_C", "NB", "NT", "UL_C", "LL_C", "CHIN")], 0] = 0.0
        self.neutral = CANONICAL_FACE * scale + shape
        gains = dict(zip(AU_NAMES, perf.au_gain))
        self.basis = {}
        for name, base in AU_BASE.items():
            # Each performer smiles in their own direction too, not only more or less.
            wobble = rng.normal(0.0, 0.2, base.shape) * np.abs(base).max(axis=1, keepdims=True)
            self.basis[name] = (base + wobble) * scale * gains[name]
        self.jaw_max = JAW_MAX_RAD * gains["jaw_open"]
        self.jaw_pivot = JAW_PIVOT * scale
        self.neck_pivot = NECK_PIVOT * scale

    def markers(self, au: dict[str, np.ndarray]) -> np.ndarray:
        """(T, 30, 3) head-frame markers for action-unit activations ``au`` (each (T,), 0..1)."""
        T = len(next(iter(au.values())))
        x = np.broadcast_to(self.neutral, (T, N_MARKERS, 3)).copy()
        for name, d in self.basis.items():
            if name in au:
                x += au[name][:, None, None] * d[None]
        jaw = au.get("jaw_open", np.zeros(T))
        ang = jaw[:, None] * self.jaw_max * JAW_WEIGHTS[None]  # (T, M): positive = chin down and back
        rel = x - self.jaw_pivot
        c, s = np.cos(ang), np.sin(ang)
        y = rel[..., 1] * c - rel[..., 2] * s
        z = rel[..., 1] * s + rel[..., 2] * c
        x[..., 1] = y + self.jaw_pivot[1]
        x[..., 2] = z + self.jaw_pivot[2] + JAW_SLIDE_MM * (jaw ** 2)[:, None] * JAW_WEIGHTS[None]
        return x


def rotation(pitch: np.ndarray, yaw: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations: pitch about x (positive nods the face down), yaw about y, roll about z."""
    cp, sp, cy, sy, cr, sr = (np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw),
                              np.cos(roll), np.sin(roll))
    one, zero = np.ones_like(pitch), np.zeros_like(pitch)
    Rx = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, cp, -sp], -1),
                   np.stack([zero, sp, cp], -1)], -2)
    Ry = np.stack([np.stack([cy, zero, sy], -1), np.stack([zero, one, zero], -1),
                   np.stack([-sy, zero, cy], -1)], -2)
    Rz = np.stack([np.stack([cr, -sr, zero], -1), np.stack([sr, cr, zero], -1),
                   np.stack([zero, zero, one], -1)], -2)
    return Ry @ Rx @ Rz


def pose_head(markers: np.ndarray, pivot: np.ndarray, pitch: np.ndarray, yaw: np.ndarray,
              roll: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Rotate the head about the neck ``pivot`` and shift it (T, 3): head frame -> lab frame."""
    R = rotation(pitch, yaw, roll)
    return np.einsum("tij,tmj->tmi", R, markers - pivot) + pivot + shift[:, None]


def capture(markers: np.ndarray, rng: np.random.Generator, noise_mm: float = 0.3,
            dropouts: float = 1.5, max_dropout: int = 8) -> np.ndarray:
    """What an optical system records: isotropic noise of ``noise_mm`` RMS (3D) and a Poisson
    number (mean ``dropouts``) of short runs of 1..``max_dropout`` frames where one marker is lost."""
    out = markers + rng.normal(0.0, noise_mm / np.sqrt(3.0), markers.shape)
    T = markers.shape[0]
    for _ in range(rng.poisson(dropouts)):
        j = rng.integers(0, N_MARKERS)
        n = int(rng.integers(1, max_dropout + 1))
        s = int(rng.integers(1, max(2, T - n - 1)))
        out[s: s + n, j] = np.nan
    return out
