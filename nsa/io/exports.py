"""The marker exports of the capture systems labs use, parsed from their text layouts: Vicon
Nexus's CSV ("Trajectories" section), OptiTrack Motive's CSV (format 1.2x) and TRC (OpenSim's
marker format, written by Cortex and many converters).

Each parser returns the file's markers as they stand (:class:`Export`: the file's names, its
units, NaN where a marker was not seen, one row per frame number from the first to the last);
``nsa.io.mocap.read_motion`` turns that into a :class:`nsa.io.mocap.Motion` in mm. Columns are
chosen by their header cells, never by position, so the columns these systems add beside marker
positions (Motive's rigid bodies and marker quality, Vicon's velocities) are skipped wherever
they sit.

Axes are left as the file has them (Vicon: Z up; Motive's default: Y up; TRC: the writer's).
nsa aligns skull-aligned takes per frame onto its head frame, which removes any world frame; an
``align = "none"`` data set is placed by one transform for the whole set, so its takes must share
one frame (docs/CORPUS.md).
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nsa.errors import InputError

VICON_SECTIONS = ("Devices", "Trajectories", "Model Outputs", "Joints", "Segments")
MOTIVE_UNITS = {"millimeters": "mm", "centimeters": "cm", "meters": "m"}
#: What ``read_motion`` tells a user whose CSV is none of these.
CSV_LAYOUTS = ("nsa marker CSV (time_s, NAME_X, NAME_Y, NAME_Z, ...; AnimFace's too)",
               "Live Link Face (Timecode, BlendShapeCount, ...)",
               "Vicon Nexus (a 'Trajectories' or 'Devices' section)",
               "OptiTrack Motive 1.2x (first line 'Format Version,...')")


@dataclass(frozen=True)
class Export:
    """Markers as a file holds them (``layout``: the system's name, for messages): ``points``
    (T, M, 3) in ``units[m]`` per marker, NaN where unseen, row k at frame ``first_frame + k``."""

    layout: str
    names: tuple[str, ...]
    points: np.ndarray
    fps: float
    units: tuple[str, ...]
    first_frame: int


def csv_layout(path: Path) -> str:
    """``"vicon"``, ``"motive"`` or ``"nsa"`` (nsa's own CSV, AnimFace's, Live Link Face's) from a
    CSV's first non-empty line; a line none of them starts is an InputError naming the layouts."""
    try:
        with path.open(newline="", encoding="utf-8-sig", errors="replace") as f:
            for line in f:
                if line.strip().strip(","):
                    break
            else:
                raise InputError("empty CSV: no line names a layout; tried " + "; ".join(CSV_LAYOUTS), path=path)
    except OSError as e:
        raise InputError(f"cannot read ({e.strerror})", path=path) from e
    try:
        cells = [c.strip() for c in next(csv.reader([line]))]
    except csv.Error as e:
        raise InputError(f"not readable as CSV ({e})", path=path) from e
    first = cells[0]
    if first in VICON_SECTIONS:
        return "vicon"
    if first.lower() == "format version":
        return "motive"
    if first.startswith("#") or any(c.lower() in ("time_s", "time", "t", "timecode") for c in cells):
        return "nsa"
    raise InputError(f"no marker layout nsa knows starts with {line.strip()[:60]!r}{_layout_hint(line, cells)}; "
                     "tried " + "; ".join(CSV_LAYOUTS), path=path)


def separator_hint(line: str) -> str:
    """`` (cells separated by semicolons: ...)`` for a CSV line with no comma and another separator
    (a spreadsheet saved in a comma-decimal locale writes ';'; tab-separated text), else ``""``."""
    for sep, what in ((";", "semicolons"), ("\t", "tabs")):
        if "," not in line and sep in line:
            return (f" (cells separated by {what}: nsa reads commas between cells and '.' in numbers; save it as "
                    "comma-separated CSV)")
    return ""


def _layout_hint(line: str, cells: list[str]) -> str:
    """What a near miss of nsa's own layout most likely is: another separator, or a time column in
    other units than seconds."""
    if separator_hint(line):
        return separator_hint(line)
    head = cells[0].lower()
    if head.startswith("time") and head not in ("time_s", "time"):
        return f" (a time column {cells[0]!r}: nsa reads 'time_s', in seconds)"
    return ""


# --- shared -----------------------------------------------------------------------------------------
def _number(text: str, path: Path, lineno: int, what: str) -> float:
    """A data cell: empty or NaN is a gap (NaN), anything else a finite number."""
    t = text.strip()
    if not t:
        return np.nan
    try:
        v = float(t)
    except ValueError:
        raise InputError(f"line {lineno}: {what} is {t[:20]!r}, not a number (a gap is an empty field)",
                         path=path) from None
    if np.isinf(v):
        raise InputError(f"line {lineno}: {what} is infinite (a gap is an empty field)", path=path)
    return v


def _float(text: str) -> float:
    try:
        return float(text.strip())
    except ValueError:
        return np.nan


def _rate(text: str, path: Path, lineno: int, what: str) -> float:
    fps = _float(text)
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"line {lineno}: {what} must be a positive frame rate, got {text.strip()!r}", path=path)
    return fps


def _frame(text: str, path: Path, lineno: int, what: str) -> int:
    v = _float(text)
    if not (np.isfinite(v) and abs(v) < 2.0 ** 53 and v == int(v)):
        raise InputError(f"line {lineno}: {what} {text.strip()!r} is not a whole frame number", path=path)
    return int(v)


def _rows(path: Path, lines: Sequence[tuple[int, list[str]]], frame_col: int, columns: np.ndarray,
          what: str) -> tuple[np.ndarray, int]:
    """Data ``lines`` ((line number, cells)) as (T, M, 3) on their frame grid (frame numbers from
    ``frame_col``; a frame number missing in between -- a frame the system dropped -- is a row of
    NaN: a gap to fill; more missing than present is an error) and the first frame number.
    ``columns`` (M, 3) are the cells of each marker's X, Y, Z."""
    if not lines:
        raise InputError(f"the {what} has no data rows", path=path)
    need = int(columns.max()) + 1
    flat = columns.reshape(-1).tolist()
    frames = np.empty(len(lines), dtype=np.int64)
    out = np.empty((len(lines), columns.size))
    for i, (lineno, cells) in enumerate(lines):
        if len(cells) < need:
            raise InputError(f"line {lineno} has {len(cells)} fields, the {what}'s header needs {need} "
                             "(a truncated row?)", path=path)
        frames[i] = _frame(cells[frame_col], path, lineno, "frame number")
        try:
            out[i] = [float(cells[j]) if cells[j].strip() else np.nan for j in flat]
        except ValueError:
            out[i] = [_number(cells[j], path, lineno, f"field {j + 1}") for j in flat]
    if np.isinf(out).any():
        i = int(np.flatnonzero(np.isinf(out).any(axis=1))[0])
        _ = [_number(lines[i][1][j], path, lines[i][0], f"field {j + 1}") for j in flat]
    out = out.reshape(len(lines), *columns.shape)
    step = np.diff(frames)
    if np.any(step <= 0):
        i = int(np.flatnonzero(step <= 0)[0])
        raise InputError(f"line {lines[i + 1][0]}: frame {frames[i + 1]} does not come after frame {frames[i]}",
                         path=path)
    span = int(frames[-1] - frames[0]) + 1
    if span > 2 * len(lines):
        raise InputError(f"frames {frames[0]}..{frames[-1]} hold only {len(lines)} rows: more than half the "
                         "frame numbers are missing (a frame number is wrong?)", path=path)
    grid = np.full((span, *columns.shape), np.nan)
    grid[frames - frames[0]] = out
    return grid, int(frames[0])


def _unique(names: list[str], path: Path, where: str) -> tuple[str, ...]:
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise InputError(f"{where}: marker {dup!r} appears twice", path=path)
    if not names:
        raise InputError(f"{where}: no marker X/Y/Z columns", path=path)
    return tuple(names)


def _read_cells(path: Path, delimiter: str) -> list[tuple[int, list[str]]]:
    """Every line as (line number, cells), blank lines as empty lists (they end Vicon sections)."""
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:
            return [(k, [] if not "".join(r).strip() else r)
                    for k, r in enumerate(csv.reader(f, delimiter=delimiter), 1)]
    except UnicodeDecodeError as e:
        raise InputError(f"not UTF-8 text (byte {e.start}: {e.reason})", path=path) from e
    except csv.Error as e:
        raise InputError(f"not readable as delimited text ({e})", path=path) from e


# --- Vicon Nexus ------------------------------------------------------------------------------------
def read_vicon_csv(path: Path) -> Export:
    """The ``Trajectories`` section of a Nexus CSV export: title, rate, names (``Subject:Marker``
    over its X, Y, Z), roles (``Frame, Sub Frame, X, Y, Z, ...``), units, data up to a blank line
    or the next section. Other sections (Devices, Model Outputs) are skipped whole."""
    lines = _read_cells(path, ",")
    start = next((i for i, (_, c) in enumerate(lines) if c and c[0].strip() == "Trajectories"), None)
    if start is None:
        titles = [c[0].strip() for _, c in lines if c and c[0].strip() in VICON_SECTIONS]
        raise InputError(f"a Vicon Nexus CSV without a Trajectories section (it has {titles}): export the "
                         "trajectories too", path=path)
    head = lines[start + 1: start + 5]
    if len(head) < 4 or not all(c for _, c in head):
        raise InputError(f"line {lines[start][0]}: the Trajectories section ends before its rate, names, "
                         "roles and units lines", path=path)
    (rate_no, rate_row), (_, names_row), (roles_no, roles), (units_no, units_row) = head
    fps = _rate(rate_row[0], path, rate_no, "the Trajectories rate")
    roles = [r.strip() for r in roles]
    if roles[:2] != ["Frame", "Sub Frame"]:
        raise InputError(f"line {roles_no}: expected 'Frame,Sub Frame,X,Y,Z,...', got {','.join(roles[:5])!r}",
                         path=path)
    starts = [j for j, n in enumerate(names_row) if n.strip() and j >= 2] + [max(len(roles), len(names_row))]
    names, cols = [], []
    for j0, j1 in zip(starts, starts[1:]):
        own = {roles[j]: j for j in range(j1 - 1, j0 - 1, -1) if j < len(roles)}  # the first X, Y, Z
        if all(a in own for a in "XYZ"):
            names.append(names_row[j0].strip())
            cols.append([own[a] for a in "XYZ"])
    columns = np.array(cols, dtype=np.int64).reshape(-1, 3)
    where = f"line {roles_no}"
    names_t = _unique(names, path, where)
    units = []
    for n, c in zip(names_t, columns):
        u = {units_row[j].strip() if j < len(units_row) else "" for j in c}
        if len(u) != 1 or not next(iter(u)):
            raise InputError(f"line {units_no}: marker {n!r} has units {sorted(u)}, expected one unit (mm)",
                             path=path)
        units.append(u.pop())
    data = []
    for lineno, cells in lines[start + 5:]:
        if not cells or cells[0].strip() in VICON_SECTIONS:
            break
        data.append((lineno, cells))
    sub = [(k, c) for k, c in data if len(c) > 1 and c[1].strip() not in ("", "0")]
    if sub:
        raise InputError(f"line {sub[0][0]}: Sub Frame {sub[0][1][1].strip()!r}; trajectories are at the "
                         "marker rate (Sub Frame 0)", path=path)
    points, first = _rows(path, data, 0, columns, "Trajectories section")
    return Export("Vicon Nexus", names_t, points, fps, tuple(units), first)


# --- OptiTrack Motive -------------------------------------------------------------------------------
def read_motive_csv(path: Path) -> Export:
    """A Motive CSV (format 1.2x): line 1 ``key,value,...`` pairs (``Export Frame Rate``, ``Length
    Units``), then the Type / Name / ID / component / axis header rows, then ``Frame, Time, ...``
    data. Only ``Marker`` columns of component ``Position`` are markers; ``Unlabeled ...`` points
    (no fixed point: Motive re-labels them) and rigid bodies are skipped. Length units absent from
    line 1 are given as ``""`` (the caller's units then apply)."""
    lines = _read_cells(path, ",")
    filled = [x for x in lines if x[1]]
    if not filled:
        raise InputError("empty CSV", path=path)
    (first_no, first), body = filled[0], filled[1:]
    meta = {first[i].strip().lower(): first[i + 1].strip() for i in range(0, len(first) - 1, 2)}
    rate_key = next((k for k in ("export frame rate", "capture frame rate") if meta.get(k)), None)
    if rate_key is None:
        raise InputError(f"line {first_no}: no 'Export Frame Rate' (nor 'Capture Frame Rate')", path=path)
    fps = _rate(meta[rate_key], path, first_no, f"'{rate_key.title()}'")
    raw_units = meta.get("length units", "")
    units = MOTIVE_UNITS.get(raw_units.lower(), "" if not raw_units else None)
    if units is None:
        raise InputError(f"line {first_no}: Length Units {raw_units!r}; expected {sorted(MOTIVE_UNITS)}",
                         path=path)
    axis_at = next((i for i, (_, c) in enumerate(body) if c[0].strip().lower() == "frame"), None)
    if axis_at is None:
        raise InputError("no 'Frame,Time (Seconds),X,Y,Z,...' header row", path=path)
    label = {}
    for lineno, cells in body[:axis_at]:
        key = next((c.strip() for c in cells[:2] if c.strip()), "")
        label[key.lower() if key.lower() in ("type", "name", "id") else "component"] = (lineno, cells)
    missing = [k for k in ("type", "name", "component") if k not in label]
    if missing:
        raise InputError(f"header rows {missing} missing before line {body[axis_at][0]} "
                         "(Type, Name, ID, component, axis)", path=path)
    axis_no, axes = body[axis_at]

    def cell(row: str, j: int) -> str:
        cells = label[row][1]
        return cells[j].strip() if j < len(cells) else ""

    found: dict[str, dict[str, int]] = {}
    for j in range(2, len(axes)):
        if (cell("type", j) == "Marker" and cell("component", j) == "Position"
                and axes[j].strip() in ("X", "Y", "Z") and not cell("name", j).startswith("Unlabeled")):
            found.setdefault(cell("name", j), {})[axes[j].strip()] = j
    names = [n for n, c in found.items() if set(c) == {"X", "Y", "Z"}]
    names_t = _unique(names, path, f"line {label['name'][0]}")
    columns = np.array([[found[n][a] for a in "XYZ"] for n in names_t], dtype=np.int64)
    points, first_frame = _rows(path, body[axis_at + 1:], 0, columns, "Motive export")
    return Export("OptiTrack Motive", names_t, points, fps, (units,) * len(names_t), first_frame)


# --- TRC --------------------------------------------------------------------------------------------
def read_trc(path: Path) -> Export:
    """A TRC file (tab-separated): ``PathFileType`` line, a key line and its value line
    (``DataRate``, ``NumFrames``, ``NumMarkers``, ``Units``), ``Frame# Time NAME..`` (each name over
    its X, Y, Z), ``X1 Y1 Z1 ...``, then data. A NumFrames or NumMarkers that disagrees with the
    data is refused: a copy cut at a line end is then caught, and a hand-made header is one edit."""
    lines = [x for x in _read_cells(path, "\t") if x[1]]
    if len(lines) < 5 or lines[0][1][0].strip() != "PathFileType":
        raise InputError("not a TRC file: expected a 'PathFileType' line, a header key line and its values, "
                         "'Frame#  Time  NAME...' and 'X1 Y1 Z1...' before the data", path=path)
    (keys_no, keys), (vals_no, vals), (names_no, names_row) = lines[1], lines[2], lines[3]
    head = {k.strip(): (vals[i].strip() if i < len(vals) else "") for i, k in enumerate(keys) if k.strip()}
    for k in ("DataRate", "NumFrames", "NumMarkers", "Units"):
        if not head.get(k):
            raise InputError(f"line {keys_no}: no {k} in the header (values on line {vals_no})", path=path)
    fps = _rate(head["DataRate"], path, vals_no, "DataRate")
    if names_row[0].strip() != "Frame#":
        raise InputError(f"line {names_no}: expected 'Frame#\\tTime\\tNAME...', got {names_row[0].strip()!r}",
                         path=path)
    axes_no, axes = lines[4]
    named = [(j, n.strip()) for j, n in enumerate(names_row) if j >= 2 and n.strip()]
    if len(named) > 1 and [j for j, _ in named] == list(range(2, 2 + len(named))):
        # Names not padded over their three columns (some exporters write each once): the i-th
        # name's columns are those of X<i>, Y<i>, Z<i> on the axis line.
        named = [(2 + 3 * i, n) for i, (_, n) in enumerate(named)]
        expect = [[f"{a}{i + 1}" for a in "XYZ"] for i in range(len(named))]
    else:
        expect = [list("XYZ")] * len(named)
    names, cols = [], []
    for (j, n), want in zip(named, expect):
        got = [axes[j + a].strip() if j + a < len(axes) else "" for a in range(3)]
        if [g[:len(w)].upper() for g, w in zip(got, want)] != [w.upper() for w in want]:
            raise InputError(f"line {axes_no}: marker {n!r}'s columns are {got}, expected {', '.join(want)}",
                             path=path)
        names.append(n)
        cols.append([j, j + 1, j + 2])
    names_t = _unique(names, path, f"line {names_no}")
    for key, have in (("NumMarkers", len(names_t)), ("NumFrames", len(lines) - 5)):
        said = _frame(head[key], path, vals_no, key)
        if said != have:
            kind = "markers named" if key == "NumMarkers" else "data rows"
            raise InputError(f"line {vals_no}: {key} is {said} but the file holds {have} {kind}"
                             f"{' (truncated?)' if key == 'NumFrames' and have < said else ''}; "
                             f"correct the header or the file", path=path)
    points, first = _rows(path, lines[5:], 0, np.array(cols, dtype=np.int64), "TRC")
    return Export("TRC", names_t, points, fps, (head["Units"],) * len(names_t), first)
