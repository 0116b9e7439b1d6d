"""The canonical head frame: an average adult neutral face that fixes the axes and origin.

Head frame (mm): x towards the performer's left, y up, z out of the face, origin near the centre
of the head (between the ears). The Preprocessor places its reference face in this frame by a
rigid fit of the skull markers, so aligned markers mean the same thing whatever the capture
volume's axes were (the corpus, a Qualisys lab, the AnimFace Maya scene).
"""

from __future__ import annotations

import numpy as np

from nsa.markers import MARKER_INDEX, MARKER_NAMES, N_MARKERS

# An average adult neutral face (mm). Left markers at +x; the right side mirrors them.
_HALF: dict[str, tuple[float, float, float]] = {
    "FH_L": (34, 76, 86), "FH_C": (0, 82, 96),
    "NB": (0, 36, 99), "NT": (0, 2, 120),
    "BR_IN_L": (14, 49, 97), "BR_MID_L": (31, 53, 92), "BR_OUT_L": (47, 47, 78),
    "LID_UP_L": (32, 37, 90), "LID_LO_L": (32, 25, 89),
    "CHK_L": (45, 6, 84), "NL_L": (24, -14, 97),
    "UL_C": (0, -24, 109), "UL_L": (11, -26, 105),
    "LL_C": (0, -37, 106), "LL_L": (11, -35, 102),
    "MC_L": (24, -31, 97),
    "CHIN": (0, -70, 99), "JAW_L": (48, -49, 66),
}


def _template() -> np.ndarray:
    out = np.zeros((N_MARKERS, 3))
    for name in MARKER_NAMES:
        if name in _HALF:
            out[MARKER_INDEX[name]] = _HALF[name]
        else:
            x, y, z = _HALF[name[:-1] + "L"]
            out[MARKER_INDEX[name]] = (-x, y, z)
    return out


CANONICAL_FACE = _template()
CANONICAL_FACE.setflags(write=False)
