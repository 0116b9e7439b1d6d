"""Servo trajectory CSV: ``time_s`` then one column per servo, radians of joint angle.

What the live path records (``servos.csv``), what replay writes before anything moves
(``servos.csv``, ``servos_sent.csv``) and what ``nsa sim play`` reads. The reader is the generic
track reader (``nsa.io.mocap.read_tracks``: header, numbers, an even time step) plus what makes the
tracks servo angles: every column names a servo, and a servo without a column holds its neutral.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from nsa.errors import InputError
from nsa.io.atomic import atomic_path
from nsa.io.mocap import read_tracks


# Rows formatted and written this many at a time: a ten-minute replay's text (7 MB) was built
# whole, as Python strings, before the write (22 MB traced per file).
ROWS_PER_WRITE = 4096


def write_servo_csv(path: str | Path, names: Sequence[str], q: np.ndarray, fps: float) -> Path:
    """``q`` (T, n) rad in ``names`` order, one row per frame at ``fps``; written atomically.
    A NaN (a frame a latched fault did not send) is written as ``nan``."""
    q = np.asarray(q, dtype=float).reshape(-1, len(names))
    with atomic_path(path) as tmp, tmp.open("w") as f:
        f.write(",".join(("time_s", *names)) + "\n")
        for a in range(0, len(q), ROWS_PER_WRITE):
            t = np.arange(a, min(len(q), a + ROWS_PER_WRITE)) / float(fps)
            rows = np.column_stack([t, q[a:a + ROWS_PER_WRITE]])
            f.write("".join(",".join(f"{v:.6f}" for v in row) + "\n" for row in rows))
    return Path(path)


def read_servo_csv(path: str | Path, names: Sequence[str],
                   neutral: Sequence[float]) -> tuple[np.ndarray, float]:
    """``((T, n) rad in ``names`` order, fps)``. Columns may come in any order; a servo with no
    column holds its ``neutral`` angle; a column that names no servo is an error."""
    tracks = read_tracks(path)
    unknown = [c for c in tracks.names if c not in names]
    if unknown:
        raise InputError(f"unknown servo column(s) {', '.join(unknown)}; servos are {', '.join(names)}",
                         path=path, field="header")
    out = np.repeat(np.asarray(neutral, dtype=float)[None], len(tracks.values), axis=0)
    for j, name in enumerate(tracks.names):
        out[:, list(names).index(name)] = tracks.values[:, j]
    return out, tracks.fps


def is_servo_csv(path: str | Path, names: Sequence[str]) -> bool:
    """Whether ``path`` is a CSV whose header names any of ``names`` (else: a marker file)."""
    path = Path(path)
    if path.suffix.lower() != ".csv" or not path.is_file():
        return False
    with path.open(newline="") as f:
        for row in csv.reader(f):
            if row and not row[0].lstrip().startswith("#"):
                return any(h.strip() in names for h in row)
    return False
