"""Synthetic ARKit-style tracks from the corpus's face-rig controls.

A phone's face tracking (ARKit, Live Link Face) reports blendshape weights in 0..1 rather than
markers. The corpus drives its markers from action-unit controls (``nsa.corpus.face.AU_NAMES``);
each ARKit blendshape below is the control (or blend of controls) that describes the same facial
action, so a tracks take and the marker take of the same seed are two captures of one face. The
generator's controls are symmetric, so Left and Right weights agree except for the tracking noise.

What the tracker adds: independent Gaussian noise per channel and frame (``TRACKING_NOISE``, in
weight units) and clipping to 0..1, as a tracker reports.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from nsa.arkit import ARKIT_NAMES

#: Weight-unit noise of a phone face tracker on a still face (order of magnitude of ARKit's jitter).
TRACKING_NOISE = 0.02

# ARKit blendshape -> {corpus control: coefficient}; the weight is the clipped weighted sum.
CONTROL_BLENDS: dict[str, dict[str, float]] = {
    "jawOpen": {"jaw_open": 1.0},
    "mouthSmileLeft": {"lip_corner_pull": 1.0}, "mouthSmileRight": {"lip_corner_pull": 1.0},
    "mouthFrownLeft": {"lip_corner_depress": 1.0}, "mouthFrownRight": {"lip_corner_depress": 1.0},
    "mouthStretchLeft": {"lip_stretch": 1.0}, "mouthStretchRight": {"lip_stretch": 1.0},
    "mouthUpperUpLeft": {"upper_lip_raise": 1.0}, "mouthUpperUpRight": {"upper_lip_raise": 1.0},
    "mouthPucker": {"lip_round": 1.0}, "mouthFunnel": {"lip_round": 0.5},
    "cheekSquintLeft": {"cheek_raise": 1.0}, "cheekSquintRight": {"cheek_raise": 1.0},
    "browInnerUp": {"inner_brow_raise": 1.0, "brow_raise": 0.5},
    "browOuterUpLeft": {"brow_raise": 1.0}, "browOuterUpRight": {"brow_raise": 1.0},
    "browDownLeft": {"brow_lower": 1.0}, "browDownRight": {"brow_lower": 1.0},
    "eyeBlinkLeft": {"lid_close": 1.0}, "eyeBlinkRight": {"lid_close": 1.0},
    "eyeSquintLeft": {"squint": 1.0}, "eyeSquintRight": {"squint": 1.0},
    "noseSneerLeft": {"nose_wrinkle": 1.0}, "noseSneerRight": {"nose_wrinkle": 1.0},
}
#: The channels a synthetic tracks take holds, in ARKit's order.
TRACK_CHANNELS: tuple[str, ...] = tuple(n for n in ARKIT_NAMES if n in CONTROL_BLENDS)


def controls_to_arkit(controls: Mapping[str, np.ndarray], rng: np.random.Generator | None = None,
                      noise: float = TRACKING_NOISE) -> np.ndarray:
    """``(T, len(TRACK_CHANNELS))`` ARKit weights in 0..1 from per-frame corpus controls, with
    tracker noise drawn from ``rng`` (none without one)."""
    T = len(next(iter(controls.values())))
    out = np.zeros((T, len(TRACK_CHANNELS)))
    for j, name in enumerate(TRACK_CHANNELS):
        for control, coef in CONTROL_BLENDS[name].items():
            out[:, j] += coef * np.asarray(controls[control], dtype=np.float64)
    if rng is not None and noise > 0:
        out += rng.normal(0.0, noise, out.shape)
    return np.clip(out, 0.0, 1.0)
