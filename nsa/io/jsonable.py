"""JSON output of numpy values: the one ``default=`` hook every JSON writer in the project uses
(fitted artefacts are ``nsa.io.arrayfile`` files)."""

from __future__ import annotations

from typing import Any

import numpy as np


def json_default(o: Any) -> Any:
    """``json.dumps(..., default=json_default)``: numpy scalars and arrays as plain values."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
