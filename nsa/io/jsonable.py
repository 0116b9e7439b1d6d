"""JSON output of numpy values: the one ``default=`` hook every JSON writer in the project uses."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from nsa.errors import ModelFileError


def json_default(o: Any) -> Any:
    """``json.dumps(..., default=json_default)``: numpy scalars and arrays as plain values."""
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def read_record(path: str | Path, fmt: str, version: int) -> dict[str, Any]:
    """A JSON record written with ``{"format": fmt, "format_version": version, ...}``; a file that
    is not valid JSON, or of another format or version, is a ModelFileError naming the file."""
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ModelFileError(f"not valid JSON: {e}", path=path) from e
    if not isinstance(record, dict) or record.get("format") != fmt or record.get("format_version") != version:
        got = record if isinstance(record, dict) else {}
        raise ModelFileError(f"expected {fmt} version {version}, got {got.get('format')!r} version "
                             f"{got.get('format_version')!r}", path=path, field="format_version")
    return record
