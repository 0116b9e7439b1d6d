"""JSON output of numpy values: the one ``default=`` hook every JSON writer in the project uses
(fitted artefacts are ``nsa.io.arrayfile`` files), and ``finite`` for documents other programs
parse (Python writes NaN and inf as ``NaN`` / ``Infinity``, which is not JSON)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def json_default(o: Any) -> Any:
    """``json.dumps(..., default=json_default)``: numpy scalars and arrays as plain values."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def finite(o: Any) -> Any:
    """``o`` with every non-finite float (NaN, +-inf; numpy's too) replaced by ``None``, so the
    document is strict JSON (``allow_nan=False`` holds)."""
    if isinstance(o, dict):
        return {k: finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [finite(v) for v in o]
    if isinstance(o, np.ndarray):
        return finite(o.tolist())
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, np.generic):
        return o.item()
    return o
