"""ARKit's 52 face blendshape names (Apple ARFaceAnchor.BlendShapeLocation; Live Link Face writes
the same names with a capital first letter), each a weight in 0..1.

Shared by the synthetic ARKit-style tracks (``nsa.corpus.tracks``) and the blendshape -> servo
mapping table (``nsa.retarget_tracks``, config/arkit_map.toml).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

ARKIT_NAMES: tuple[str, ...] = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
    "eyeSquintLeft", "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight",
    "eyeLookOutRight", "eyeLookUpRight", "eyeSquintRight", "eyeWideRight",
    "jawForward", "jawLeft", "jawRight", "jawOpen",
    "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft",
    "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight",
    "mouthStretchLeft", "mouthStretchRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower",
    "mouthShrugUpper", "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft",
    "mouthLowerDownRight", "mouthUpperUpLeft", "mouthUpperUpRight",
    "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft", "browOuterUpRight",
    "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft", "noseSneerRight",
    "tongueOut",
)

# Live Link Face writes the head's and the eyes' rotation after the 52 weights. The app does not
# document their units, so no map drives a servo from them; a map can list them as unused.
LIVE_LINK_POSE_NAMES: tuple[str, ...] = (
    "HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
    "RightEyeYaw", "RightEyePitch", "RightEyeRoll",
)

_BY_KEY = {n.lower(): n for n in ARKIT_NAMES}
_POSE_KEY = {n.lower(): n for n in LIVE_LINK_POSE_NAMES}


def arkit_name(channel: str) -> str | None:
    """The ARKit name a channel stands for, matched without case (``EyeBlinkLeft`` from Live Link
    Face is ``eyeBlinkLeft``); None when it is none of the 52."""
    return _BY_KEY.get(channel.strip().lower())


def live_link_pose_name(channel: str) -> str | None:
    """The Live Link Face head/eye rotation a channel stands for, without case; None otherwise."""
    return _POSE_KEY.get(channel.strip().lower())


def clip_weights(names: Sequence[str], values: np.ndarray) -> np.ndarray:
    """``values`` (T, C) with the channels among ``names`` that are ARKit blendshapes clipped to
    0..1, the range ARKit defines every coefficient in: a synthesis overshoots it a little
    (PCA reconstruction), and an engine importing the file expects it. Other channels (Live Link
    Face's head/eye rotations, EMA coordinates) are returned as they are."""
    cols = [j for j, n in enumerate(names) if arkit_name(n) is not None]
    out = np.array(values, dtype=np.float64, copy=True)
    out[:, cols] = np.clip(out[:, cols], 0.0, 1.0)
    return out
