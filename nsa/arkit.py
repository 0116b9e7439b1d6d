"""ARKit's 52 face blendshape names (Apple ARFaceAnchor.BlendShapeLocation; Live Link Face writes
the same names with a capital first letter), each a weight in 0..1.

Shared by the synthetic ARKit-style tracks (``nsa.corpus.tracks``) and the blendshape -> servo
mapping table (``nsa.retarget_tracks``, config/arkit_map.toml).
"""

from __future__ import annotations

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

_BY_KEY = {n.lower(): n for n in ARKIT_NAMES}


def arkit_name(channel: str) -> str | None:
    """The ARKit name a channel stands for, matched without case (``EyeBlinkLeft`` from Live Link
    Face is ``eyeBlinkLeft``); None when it is none of the 52."""
    return _BY_KEY.get(channel.strip().lower())
