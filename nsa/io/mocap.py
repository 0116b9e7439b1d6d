"""Motion capture file formats in and out: C3D (ezc3d), Qualisys TSV, marker CSV, generic CSV
tracks (and Live Link Face's CSV export, read as tracks); Vicon Nexus CSV, OptiTrack Motive CSV
and TRC in (parsed by ``nsa.io.exports``).

Every reader returns a :class:`Motion` in millimetres with NaN where a marker was not seen, in
the file's own marker layout. Cleaning a take (mapping onto the canonical 30, gap filling,
resampling) is ``nsa.prep.markers``; ``nsa.prep.markers.load_markers`` is the whole import chain.
"""

from __future__ import annotations

import csv
import logging
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nsa.arkit import ARKIT_NAMES, LIVE_LINK_POSE_NAMES, arkit_name, live_link_pose_name
from nsa.errors import InputError
from nsa.io.c3dcheck import check_c3d
from nsa.io.exports import Export, csv_layout, read_motive_csv, read_trc, read_vicon_csv, separator_hint
from nsa.io.atomic import atomic_path, write_text

log = logging.getLogger(__name__)

UNIT_SCALE: dict[str, float] = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


@dataclass(frozen=True)
class Motion:
    """Marker trajectories: ``points`` (T, M, 3) float64 in mm, NaN where a marker is missing."""

    names: tuple[str, ...]
    points: np.ndarray
    fps: float
    path: Path | None = None
    source_units: str = "mm"
    source_fps: float | None = None  # the file's own rate, once resampled to ``fps``
    # "none": the capture mapping says the frames are in head space (``nsa.prep.markers``)
    align: str = "skull"

    @property
    def n_frames(self) -> int:
        return int(self.points.shape[0])

    def marker(self, name: str) -> np.ndarray:
        return self.points[:, self.names.index(name)]


@dataclass(frozen=True)
class Tracks:
    """Generic per-frame channels (blendshape weights, EMA coordinates...): ``values`` (T, D)."""

    names: tuple[str, ...]
    values: np.ndarray
    fps: float
    path: Path | None = None
    source_fps: float | None = None  # the file's own rate, once resampled to ``fps``


def unit_scale(units: str | None, path: Path | None, field_name: str = "units") -> float:
    """Millimetres per ``units`` (mm, cm or m; None: 1)."""
    if units is None:
        return 1.0
    u = units.strip().lower()
    if u not in UNIT_SCALE:
        raise InputError(f"unknown unit {units!r}; expected one of mm, cm, m", path=path, field=field_name)
    return UNIT_SCALE[u]


MAX_FRAME_STEP_S = 1.0  # no capture samples a face less than once a second


def _frame_grid(data: np.ndarray, ti: int, path: Path) -> tuple[np.ndarray, float]:
    """The rows of a CSV timed by column ``ti`` put on their frame grid, and its frame rate (from
    the median step). A step of k whole frames (frames a tracker or a capture app dropped: ARKit
    and optical systems leave such holes) becomes k - 1 rows of NaN, which the gap filling
    downstream interpolates like any dropout (up to 0.25 s); a step that is no whole number of
    frames is an error."""
    t = data[:, ti]
    if t.size < 2:
        raise InputError(f"need at least 2 frames to know the frame rate, got {t.size}", path=path,
                         field="time_s")
    dt = np.diff(t)
    if np.any(~np.isfinite(dt)) or np.any(dt <= 0):
        raise InputError("time_s must be finite and strictly increasing", path=path, field="time_s")
    step = float(np.median(dt))
    if step > MAX_FRAME_STEP_S:  # time in milliseconds (an app's "time" column): 16.7 "s" per frame
        raise InputError(f"time_s steps by {step:g} per frame, so {1 / step:.3g} frames per second; time_s is "
                         "in seconds (milliseconds? divide by 1000, or give the rate in a '# fps:' line)",
                         path=path, field="time_s")
    frames = np.rint(dt / step)
    if np.any(frames < 1) or np.max(np.abs(dt - frames * step)) > 0.25 * step:
        raise InputError(f"time_s is not evenly sampled (steps {dt.min():.4g}..{dt.max():.4g} s, not whole "
                         f"multiples of the usual {step:.4g} s)", path=path, field="time_s")
    fps = 1.0 / step
    fps = float(round(fps)) if abs(fps - round(fps)) < 1e-3 * fps else fps
    if np.any(frames > 1):
        rows = np.concatenate([[0], np.cumsum(frames)]).astype(np.int64)
        grid = np.full((int(rows[-1]) + 1, data.shape[1]), np.nan)
        grid[rows] = data
        grid[:, ti] = t[0] + np.arange(len(grid)) / fps
        log.info("%s: %d frame(s) missing from time_s (the longest hole %d frames) are gaps to fill",
                 path, len(grid) - len(data), int(frames.max()) - 1)
        data = grid
    return data, fps


# --- CSV ---------------------------------------------------------------------------------------
def _read_csv(path: Path) -> tuple[list[str], np.ndarray, dict[str, str]]:
    """Header, float data (empty cells and 'nan' -> NaN) and ``# key: value`` comment lines."""
    if not path.is_file():
        raise InputError("file not found", path=path)
    meta: dict[str, str] = {}
    rows: list[list[str]] = []
    header: list[str] | None = None
    try:
        with path.open(newline="", encoding="utf-8-sig") as f:
            for lineno, row in enumerate(csv.reader(f), 1):
                if not row or not "".join(row).strip():
                    continue
                if row[0].lstrip().startswith("#"):
                    m = re.match(r"#\s*([A-Za-z_]+)\s*[:=]\s*(.+)", ",".join(row).strip())
                    if m:
                        meta[m.group(1).lower()] = m.group(2).strip()
                    continue
                if header is None:
                    header = [h.strip() for h in row]
                    if len(header) == 1 and separator_hint(row[0]):  # one cell: not comma-separated
                        raise InputError(f"the header {row[0].strip()[:60]!r} (line {lineno}) is one cell"
                                         f"{separator_hint(row[0])}", path=path)
                    continue
                if len(row) != len(header):
                    raise InputError(f"line {lineno} has {len(row)} fields, the header has "
                                     f"{len(header)}", path=path)
                rows.append(row)
    except UnicodeDecodeError as e:
        raise InputError(f"not UTF-8 text (byte {e.start}: {e.reason})", path=path) from e
    except csv.Error as e:
        raise InputError(f"not a readable CSV ({e})", path=path) from e
    if header is None:
        raise InputError("empty CSV: expected a header row 'time_s,...' and data rows", path=path)
    if not rows:
        raise InputError("CSV has a header but no data rows", path=path)
    if _is_live_link(header):
        header, rows = _live_link_grid(header, rows, path, meta)
    try:
        data = np.array([[float(v) if v.strip() else np.nan for v in r] for r in rows], dtype=np.float64)
    except ValueError:
        i, j, v = next((i, j, v) for i, r in enumerate(rows) for j, v in enumerate(r)
                       if v.strip() and not _is_number(v))
        raise InputError(f"non-numeric value {v.strip()!r} in data row {i + 1} (a number, empty or "
                         f"nan expected)", path=path, field=header[j]) from None
    if np.isinf(data).any():
        row = int(np.flatnonzero(np.isinf(data).any(axis=1))[0])
        raise InputError(f"data row {row + 1} holds an infinite value (missing samples are empty or nan)",
                         path=path)
    if "frames" in meta:  # written by write_marker_csv: a copy cut at a line end is still detected
        promised = _count(meta["frames"], path, "frames")
        if promised != len(rows):
            raise InputError(f"{'truncated CSV: ' if len(rows) < promised else ''}'# frames: {promised}' "
                             f"but the file holds {len(rows)} data rows", path=path, field="frames")
    return header, data, meta


# --- Live Link Face ----------------------------------------------------------------------------
# Epic's Live Link Face app (iPhone ARKit capture) writes ``Timecode,BlendShapeCount,EyeBlinkLeft,
# ...`` with SMPTE-style ``HH:MM:SS:FF.fff`` timecodes and no frame rate. Frames the phone dropped
# are simply absent, so rows are put back on their frame grid (NaN where a frame is missing, which
# the gap filling downstream interpolates up to 0.25 s) rather than timed from row order.
LIVE_LINK_RATES = (24, 25, 30, 48, 50, 60, 120)
_TIMECODE = re.compile(r"^\s*(\d{1,2}):(\d{2}):(\d{2})[:;](\d{1,3})(?:\.\d+)?\s*$")


def _is_live_link(header: list[str]) -> bool:
    return len(header) >= 2 and header[0].lower() == "timecode" and header[1].lower() == "blendshapecount"


def _live_link_grid(header: list[str], rows: list[list[str]], path: Path,
                    meta: dict[str, str]) -> tuple[list[str], list[list[str]]]:
    """``time_s`` + the channels (``BlendShapeCount`` dropped), one row per frame of the grid;
    the frame rate (into ``meta``) is the smallest standard rate above every frame number seen."""
    hmsf = []
    for i, r in enumerate(rows):
        m = _TIMECODE.match(r[0])
        if not m:
            raise InputError(f"data row {i + 1}: timecode {r[0].strip()!r} is not HH:MM:SS:FF[.fff]",
                             path=path, field=header[0])
        hmsf.append([int(g) for g in m.groups()])
    tc = np.array(hmsf, dtype=np.int64)
    seconds = tc[:, 0] * 3600 + tc[:, 1] * 60 + tc[:, 2]
    if seconds.max() == seconds.min():
        raise InputError("the timecodes span less than one second, so the frame rate cannot be known "
                         "(Live Link Face writes none); record at least 1 s", path=path, field=header[0])
    top = int(tc[:, 3].max())
    rate = next((r for r in LIVE_LINK_RATES if r > top), None)
    if rate is None:
        raise InputError(f"frame number {top} in the timecodes is above every standard rate "
                         f"{LIVE_LINK_RATES}", path=path, field=header[0])
    seconds = np.where(seconds < seconds[0], seconds + 86400, seconds)  # a take across midnight
    frame = seconds * rate + tc[:, 3]
    if np.any(np.diff(frame) <= 0):
        i = int(np.flatnonzero(np.diff(frame) <= 0)[0])
        raise InputError(f"timecodes must increase: data row {i + 2} ({rows[i + 1][0].strip()}) does not "
                         f"come after row {i + 1} ({rows[i][0].strip()})", path=path, field=header[0])
    frame -= frame[0]
    grid: list[list[str]] = [[f"{k / rate:.6f}"] + [""] * (len(header) - 2) for k in range(int(frame[-1]) + 1)]
    for k, r in zip(frame.tolist(), rows):
        grid[k][1:] = r[2:]
    meta.setdefault("fps", str(rate))
    return ["time_s"] + header[2:], grid


def check_live_link(names: Sequence[str], fps: float, path: str | Path | None = None) -> None:
    """What ``write_live_link`` refuses, as one InputError: a rate the app does not record at, or a
    channel that is neither an ARKit weight nor a head/eye rotation (a caller checks before the work)."""
    rate = int(round(fps))
    if abs(fps - rate) > 1e-6 or rate not in LIVE_LINK_RATES:
        raise InputError(f"Live Link Face's layout needs a frame rate of {LIVE_LINK_RATES}, got "
                         f"{fps:g} fps", path=path, field="fps")
    other = [n for n in names if arkit_name(n) is None and live_link_pose_name(n) is None]
    if other:
        raise InputError(f"Live Link Face's layout holds ARKit blendshapes and head/eye rotations only; "
                         f"these channels are neither: {other[:5]}", path=path, field="channels")


# The export's own column order: ARKit's 52 capitalised, but with JawRight before JawLeft and
# MouthRight before MouthLeft (ARKit documents left first), then the nine head/eye rotations,
# always all 61 (BlendShapeCount 61). Tools that read the CSV by position (Blender add-ons, Unity
# scripts) rely on it; nsa's own reader goes by name. Live Link Face's UDP packets use ARKit's order
# instead (``nsa.live.stream``).
def _export_order() -> tuple[str, ...]:
    names = [n[0].upper() + n[1:] for n in ARKIT_NAMES]
    for left in ("JawLeft", "MouthLeft"):
        i = names.index(left)
        names[i], names[i + 1] = names[i + 1], names[i]
    return (*names, *LIVE_LINK_POSE_NAMES)


LIVE_LINK_CSV_COLUMNS: tuple[str, ...] = _export_order()


def write_live_link(path: str | Path, tracks: Tracks) -> Path:
    """``tracks`` in Live Link Face's CSV export layout (``Timecode,BlendShapeCount,EyeBlinkLeft,
    ...``), what Unreal's Live Link Face importer and tools made for the app read: exactly the
    export's 61 columns in its order (``LIVE_LINK_CSV_COLUMNS``; a blendshape or rotation the tracks
    do not hold is 0, its rest value), one row per frame with an ``HH:MM:SS:FF.000`` timecode from
    00:00:00:00 and ``BlendShapeCount`` 61. Written atomically. The frame rate must be one the app
    records at (``LIVE_LINK_RATES``): the file carries no rate, only frame numbers."""
    path = Path(path)
    check_live_link(tracks.names, tracks.fps, path)
    rate = int(round(tracks.fps))
    values = np.asarray(tracks.values, dtype=np.float64).reshape(len(tracks.values), len(tracks.names))
    column = {(arkit_name(n) or live_link_pose_name(n) or n).lower(): j for j, n in enumerate(tracks.names)}
    cols = [column.get(n.lower()) for n in LIVE_LINK_CSV_COLUMNS]
    lines = [",".join(("Timecode", "BlendShapeCount", *LIVE_LINK_CSV_COLUMNS))]
    for i in range(len(values)):
        s, f = divmod(i, rate)
        tc = f"{s // 3600:02d}:{s // 60 % 60:02d}:{s % 60:02d}:{f:02d}.000"
        row = ["0" if j is None else ("" if np.isnan(values[i, j]) else f"{values[i, j]:.6g}") for j in cols]
        lines.append(",".join((tc, str(len(LIVE_LINK_CSV_COLUMNS)), *row)))
    write_text(path, "\n".join(lines) + "\n")
    return path


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _count(text: str, path: Path, field_name: str) -> int:
    try:
        n = int(text.strip())
    except ValueError:
        n = -1
    if n < 0:
        raise InputError(f"expected a frame count, got {text.strip()!r}", path=path, field=field_name)
    return n


def _rate(text: str, path: Path, field_name: str) -> float:
    """A frame rate written in a header: a positive finite number."""
    try:
        fps = float(text.strip())
    except ValueError:
        fps = float("nan")
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"expected a positive frame rate, got {text.strip()!r}", path=path, field=field_name)
    return fps


def _time_column(header: list[str], path: Path) -> int:
    for i, h in enumerate(header):
        if h.lower() in ("time_s", "time", "t"):
            return i
    raise InputError(f"no time column; expected 'time_s' first, got {header[:3]}", path=path, field="time_s")


_AXIS = re.compile(r"^(.+?)[_ ]([XYZxyz])$")


def read_marker_csv(path: str | Path, units: str | None = None, default_units: str | None = None) -> Motion:
    """``time_s, NAME_X, NAME_Y, NAME_Z, ...`` (axis suffix in either case); other columns ignored.

    Units: ``units`` if given, else a ``# units: cm`` line in the file, else ``default_units``;
    with none of them the numbers are taken as mm and ``source_units`` is ``""`` (undeclared).
    """
    path = Path(path)
    header, data, meta = _read_csv(path)
    ti = _time_column(header, path)
    cols: dict[str, dict[str, int]] = {}
    for i, h in enumerate(header):
        m = _AXIS.match(h)
        if m and i != ti:
            cols.setdefault(m.group(1), {})[m.group(2).upper()] = i
    names = [n for n, c in cols.items() if set(c) == {"X", "Y", "Z"}]
    if not names:
        raise InputError("no marker columns; expected NAME_X, NAME_Y, NAME_Z triples (named channels -- "
                         "blendshape weights, EMA -- are tracks: a '# kind: tracks' line or the "
                         "manifest's kind column)", path=path)
    idx = np.array([[cols[n][a] for a in "XYZ"] for n in names])
    declared = units or meta.get("units") or default_units
    if "fps" in meta:
        fps = _rate(meta["fps"], path, "fps")
    else:
        data, fps = _frame_grid(data, ti, path)
    return Motion(tuple(names), data[:, idx] * unit_scale(declared or "mm", path), fps, path,
                  (declared or "").lower())


def write_marker_csv(path: str | Path, motion: Motion) -> Path:
    path = Path(path)
    t = np.arange(motion.n_frames) / motion.fps
    flat = motion.points.reshape(motion.n_frames, -1)
    header = ["time_s"] + [f"{n}_{a}" for n in motion.names for a in "XYZ"]
    lines = ["# units: mm", f"# fps: {motion.fps:g}", f"# frames: {motion.n_frames}", ",".join(header)]
    # Python floats format as numpy's do, ten times faster than numpy scalars (v != v: NaN).
    for ti, row in zip(t.tolist(), flat.tolist()):
        lines.append(f"{ti:.6f}," + ",".join("" if v != v else f"{v:.4f}" for v in row))
    write_text(path, "\n".join(lines) + "\n")
    return path


def read_tracks(path: str | Path, columns: Sequence[str] | None = None) -> Tracks:
    """Generic ``time_s, channel, ...`` CSV, or Live Link Face's ``Timecode, BlendShapeCount, ...``
    export: every column but time, or ``columns`` -- names or shell-style patterns (``"*_x"``),
    in the order given, each matching at least one column."""
    path = Path(path)
    header, data, meta = _read_csv(path)
    ti = _time_column(header, path)
    chans = [h for i, h in enumerate(header) if i != ti]
    names = chans if columns is None else select_channels(chans, columns, path)
    missing = [c for c in names if c not in header]
    if missing:
        raise InputError(f"missing column(s) {missing}; the file has {header}", path=path,
                         field=missing[0])
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise InputError(f"column {dup!r} appears more than once", path=path, field=dup)
    idx = [header.index(c) for c in names]
    if "fps" in meta:
        fps = _rate(meta["fps"], path, "fps")
    else:
        data, fps = _frame_grid(data, ti, path)
    values = data[:, idx]
    dead = [n for n, col in zip(names, values.T) if np.all(np.isnan(col))]
    if dead:
        raise InputError(f"channel(s) {dead} have no valid samples", path=path)
    return Tracks(tuple(names), values, fps, path)


def select_channels(available: Sequence[str], wanted: Sequence[str], path: Path | None = None) -> list[str]:
    """``wanted`` names or shell-style patterns resolved against ``available``, in order, each
    column once; a name or pattern that matches nothing is an InputError naming it."""
    import fnmatch

    out: list[str] = []
    for w in wanted:
        hits = [c for c in available if fnmatch.fnmatchcase(c, w)] if any(ch in w for ch in "*?[") \
            else ([w] if w in available else [])
        if not hits:
            # the same name or pattern in another case matches: say so first (patterns match with case)
            other_case = [c for c in available if fnmatch.fnmatch(c.lower(), w.lower())]
            hint = (f" (names and patterns match with case; in another case it matches {other_case[:3]}"
                    f"{'...' if len(other_case) > 3 else ''})") if other_case else ""
            raise InputError(f"missing column {w!r}{hint}; the file has {list(available)}", path=path, field=w)
        out += [h for h in hits if h not in out]
    return out


TRACKS_KIND_LINE = "# kind: tracks"


def declared_kind(path: str | Path) -> str | None:
    """What a CSV says it holds: a ``# kind: ...`` line before its header, or ``tracks`` for Live
    Link Face's own layout (None: says nothing)."""
    try:
        with Path(path).open(encoding="utf-8-sig", errors="replace") as f:
            for line in f:
                if not line.strip():
                    continue
                if not line.lstrip().startswith("#"):
                    return "tracks" if _is_live_link(next(csv.reader([line]))) else None
                m = re.match(r"#\s*kind\s*[:=]\s*(\S+)", line.strip(), re.IGNORECASE)
                if m:
                    return m.group(1).lower()
    except OSError:
        return None
    return None


def write_tracks(path: str | Path, tracks: Tracks, units: str | None = None) -> Path:
    """``time_s`` then one column per channel, with ``# kind: tracks``, ``# fps`` and ``# frames``
    lines (so a copy cut short is detected), written atomically; ``units`` goes in a comment."""
    path = Path(path)
    values = np.asarray(tracks.values, dtype=np.float64).reshape(len(tracks.values), len(tracks.names))
    lines = [TRACKS_KIND_LINE, f"# fps: {tracks.fps:g}", f"# frames: {len(values)}"]
    if units:
        lines.append(f"# units: {units}")
    lines.append(",".join(("time_s", *tracks.names)))
    t = np.arange(len(values)) / tracks.fps
    for i in range(len(values)):
        lines.append(f"{t[i]:.6f}," + ",".join("" if np.isnan(v) else f"{v:.6g}" for v in values[i]))
    write_text(path, "\n".join(lines) + "\n")
    return path


# --- C3D ---------------------------------------------------------------------------------------
def read_c3d(path: str | Path, units: str | None = None) -> Motion:
    """C3D via ezc3d; POINT:UNITS gives the units unless ``units`` overrides them."""
    import ezc3d

    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", path=path)
    layout = check_c3d(path)  # ezc3d crashes on a damaged file, and reads a cut one silently
    try:
        c = ezc3d.c3d(str(path))
    except (RuntimeError, OSError, ValueError) as e:
        raise InputError(f"cannot read C3D ({e})", path=path) from e
    point = c["parameters"]["POINT"]
    labels = list(point["LABELS"]["value"])
    i = 2
    while f"LABELS{i}" in point:  # C3D keeps labels past the 255th in LABELS2, LABELS3, ...
        labels += list(point[f"LABELS{i}"]["value"])
        i += 1
    names = _without_subject(tuple(str(n).strip() for n in labels))
    pts = np.asarray(c["data"]["points"], dtype=np.float64)
    if pts.ndim != 3 or pts.shape[1] == 0 or pts.shape[2] == 0 or not names:
        raise InputError("C3D holds no 3D points (POINT:USED is 0 or no frames)", path=path, field="POINT")
    if pts.shape[2] != layout.frames:
        raise InputError(f"the header promises {layout.frames} frames but {pts.shape[2]} were read",
                         path=path, field="frames")
    file_units = str(point["UNITS"]["value"][0]).strip() if "UNITS" in point and len(point["UNITS"]["value"]) else "mm"
    scale = unit_scale(units or file_units, path, "POINT:UNITS")
    xyz = np.transpose(pts[:3], (2, 1, 0)) * scale
    res = c["data"]["meta_points"]["residuals"]
    if res.size:
        xyz[np.transpose(res[0], (1, 0)) < 0] = np.nan
    fps = float(np.asarray(point["RATE"]["value"]).reshape(-1)[0])
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"POINT:RATE must be positive, got {fps}", path=path, field="POINT:RATE")
    return Motion(names[: xyz.shape[1]], xyz, fps, path, (units or file_units).lower())


@dataclass(frozen=True)
class AnalogChannel:
    """One analog channel of a C3D: ``samples`` (n,) float64 in the channel's ``units`` at ``rate``
    Hz (ANALOG:RATE), ``channels`` the file's analog labels. ``full_scale``: the converter's full
    scale in those units, ``2**(bits - 1)`` counts of ``|SCALE * GEN_SCALE|`` (``bits`` from
    ANALOG:BITS, else 16 for integer data: the C3D's word), 0.0 when unknown (float data without
    ANALOG:BITS)."""

    name: str
    samples: np.ndarray
    rate: float
    units: str
    channels: tuple[str, ...]
    path: Path | None = None
    full_scale: float = 0.0
    bits: int = 0


def _param(group: dict, name: str, n: int, default: float) -> np.ndarray:
    """A numeric ANALOG parameter as one value per channel (a single value applies to all)."""
    v = np.asarray(group[name]["value"], dtype=np.float64).reshape(-1) if name in group else np.zeros(0)
    if v.size == 0:
        return np.full(n, default)
    return np.resize(v, n) if v.size < n else v[:n]


def read_c3d_analog(path: str | Path, channel: str) -> AnalogChannel:
    """The analog channel labelled ``channel`` (ANALOG:LABELS, case and surrounding spaces ignored)
    of a C3D, read by ezc3d at ANALOG:RATE: the value ``(raw - OFFSET) * SCALE * GEN_SCALE`` of
    the C3D guide, in the channel's ANALOG:UNITS. Two places where ezc3d (1.7) departs from the
    guide are put right here: it subtracts ``|OFFSET|`` (OFFSET is signed), and it reads integer
    data as signed 16-bit even when ANALOG:FORMAT is ``UNSIGNED`` (then raw counts and OFFSET are
    unsigned: 0..65535). A label the file lacks is an InputError listing its channels."""
    import ezc3d

    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", path=path)
    layout = check_c3d(path)
    try:
        c = ezc3d.c3d(str(path))
    except (RuntimeError, OSError, ValueError) as e:
        raise InputError(f"cannot read C3D ({e})", path=path) from e
    group = c["parameters"].get("ANALOG", {})
    labels: list[str] = list(group["LABELS"]["value"]) if "LABELS" in group else []
    i = 2
    while f"LABELS{i}" in group:  # as POINT: labels past the 255th in LABELS2, ...
        labels += list(group[f"LABELS{i}"]["value"])
        i += 1
    names = tuple(str(n).strip() for n in labels)
    data = np.asarray(c["data"]["analogs"], dtype=np.float64)
    n = data.shape[1] if data.ndim == 3 else 0
    names = names[:n]
    if not names:
        raise InputError(f"the C3D holds no analog channels, so no audio channel {channel!r}", path=path,
                         field="ANALOG")
    want = [k for k, nm in enumerate(names) if nm.lower() == channel.strip().lower()]
    if not want:
        raise InputError(f"no analog channel {channel!r}; the file's channels: {', '.join(names)}", path=path,
                         field="ANALOG:LABELS")
    k = want[0]
    rate = float(np.asarray(group["RATE"]["value"]).reshape(-1)[0]) if "RATE" in group else 0.0
    if not (np.isfinite(rate) and rate > 0):
        raise InputError(f"ANALOG:RATE must be positive, got {rate}", path=path, field="ANALOG:RATE")
    offset = _param(group, "OFFSET", n, 0.0)[k]
    gain = _param(group, "SCALE", n, 1.0)[k] * _param(group, "GEN_SCALE", 1, 1.0)[0]
    formats = [str(f).strip().upper() for f in group["FORMAT"]["value"]] if "FORMAT" in group else []
    if not layout.float_data and formats[:1] == ["UNSIGNED"] and gain != 0:
        raw = np.rint(data[0, k] / gain + abs(offset)) % 65536  # ezc3d's signed reading, as the unsigned count
        samples = (raw - offset % 65536) * gain
    else:
        samples = data[0, k] + (abs(offset) - offset) * gain  # ezc3d took |OFFSET|; the guide says OFFSET
    units = [str(u).strip() for u in group["UNITS"]["value"]] if "UNITS" in group else []
    bits = int(_param(group, "BITS", 1, 0.0)[0]) if "BITS" in group else 0
    if not 1 <= bits <= 16:  # absent, or a value no 16-bit word holds: the integer word's own range
        bits = 0 if layout.float_data else 16
    full_scale = float(2 ** (bits - 1) * abs(gain)) if bits else 0.0
    return AnalogChannel(names[k], samples, rate, units[k] if k < len(units) else "", names, path,
                         full_scale, bits)


def _without_subject(names: tuple[str, ...]) -> tuple[str, ...]:
    """Vicon Nexus labels a subject's markers ``Subject:Marker``; with one subject in the file the
    prefix goes, so one mapping file serves every performer (unlabelled ``*12`` points keep their
    names). Two subjects' prefixes, or a name that would then repeat, keep every label as it is."""
    prefixes = {n.split(":", 1)[0] for n in names if ":" in n}
    if len(prefixes) != 1:
        return names
    bare = tuple(n.split(":", 1)[1] if ":" in n else n for n in names)
    return bare if len(set(bare)) == len(bare) and all(bare) else names


def write_c3d(path: str | Path, motion: Motion) -> Path:
    """C3D in mm; missing samples are NaN with residual -1 (the C3D convention for 'not seen')."""
    import ezc3d

    path = Path(path)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([float(motion.fps)])
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(motion.names)
    c.add_parameter("POINT", "UNITS", "mm")
    t, m = motion.points.shape[:2]
    pts = np.ones((4, m, t))
    pts[:3] = np.transpose(motion.points, (2, 1, 0))
    c["data"]["points"] = pts
    missing = np.isnan(motion.points).any(axis=2).T  # (M, T)
    c["data"]["meta_points"] = {"residuals": np.where(missing, -1.0, 0.0)[None],
                                "camera_masks": np.zeros((7, m, t), dtype=bool)}
    with atomic_path(path, suffix=".c3d") as tmp:
        c.write(str(tmp))
    return path


# --- Qualisys TSV --------------------------------------------------------------------------------
def read_qualisys_tsv(path: str | Path, units: str | None = None) -> Motion:
    """A QTM 3D TSV export (header block, MARKER_NAMES, optional Frame/Time columns), in mm.

    QTM writes an unseen marker as 0.000 0.000 0.000 or as empty cells; both become NaN.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", path=path)
    meta: dict[str, list[str]] = {}
    rows: list[list[str]] = []
    for line in path.read_text(errors="replace").splitlines():
        if not line.strip():
            continue
        parts = line.rstrip("\n").split("\t")
        key = parts[0].strip()
        if key and key.replace("_", "").isalpha() and key.isupper():
            meta[key] = parts[1:]
        elif key.lower() == "frame":
            meta["_COLUMNS"] = parts
        else:
            rows.append(parts)
    if "MARKER_NAMES" not in meta:
        raise InputError("not a Qualisys TSV: no MARKER_NAMES line", path=path, field="MARKER_NAMES")
    names = tuple(n.strip() for n in meta["MARKER_NAMES"] if n.strip())
    if not names:
        raise InputError("MARKER_NAMES lists no markers", path=path, field="MARKER_NAMES")
    if len(set(names)) != len(names):
        raise InputError("MARKER_NAMES repeats a name", path=path, field="MARKER_NAMES")
    if "FREQUENCY" not in meta:
        raise InputError("no FREQUENCY line", path=path, field="FREQUENCY")
    fps = _rate((meta["FREQUENCY"] or [""])[0], path, "FREQUENCY")
    if not rows:
        raise InputError("no data rows", path=path)
    if "NO_OF_FRAMES" in meta:  # QTM's count: a copy cut at a line end is still detected
        promised = _count((meta["NO_OF_FRAMES"] or [""])[0], path, "NO_OF_FRAMES")
        if promised != len(rows):
            raise InputError(f"{'truncated Qualisys TSV: ' if len(rows) < promised else ''}NO_OF_FRAMES "
                             f"is {promised} but the file holds {len(rows)} data rows", path=path,
                             field="NO_OF_FRAMES")
    lead = 2 if "_COLUMNS" in meta else 0
    m = len(names)
    out = np.full((len(rows), m, 3), np.nan)
    for i, r in enumerate(rows):
        vals = r[lead: lead + 3 * m]
        if len(vals) < 3 * m:
            raise InputError(f"data row {i + 1} has {len(vals)} coordinates, expected {3 * m}", path=path)
        try:
            out[i] = np.array([float(v) if v.strip() else np.nan for v in vals]).reshape(m, 3)
        except ValueError as e:
            raise InputError(f"data row {i + 1}: non-numeric value ({e})", path=path) from e
    if np.isinf(out).any():
        raise InputError("data holds an infinite value", path=path)
    out[np.all(out == 0.0, axis=2)] = np.nan
    declared = units or (meta.get("UNITS") or ["mm"])[0]
    return Motion(names, out * unit_scale(declared, path), fps, path, declared.lower())


def write_qualisys_tsv(path: str | Path, motion: Motion) -> Path:
    t, m = motion.points.shape[:2]
    head = [f"NO_OF_FRAMES\t{t}", "NO_OF_CAMERAS\t0", f"NO_OF_MARKERS\t{m}", f"FREQUENCY\t{motion.fps:g}",
            "NO_OF_ANALOG\t0", "ANALOG_FREQUENCY\t0", "DESCRIPTION\t--", "DATA_INCLUDED\t3D",
            "MARKER_NAMES\t" + "\t".join(motion.names),
            "Frame\tTime\t" + "\t".join(f"{n} {a}" for n in motion.names for a in "XYZ")]
    body = []
    for i in range(t):
        vals = ["0.000" if np.isnan(v) else f"{v:.3f}" for v in motion.points[i].reshape(-1)]
        body.append(f"{i + 1}\t{i / motion.fps:.5f}\t" + "\t".join(vals))
    write_text(path, "\n".join(head + body) + "\n")
    return Path(path)


# --- dispatch ------------------------------------------------------------------------------------
def read_motion(path: str | Path, units: str | None = None, default_units: str | None = None) -> Motion:
    """Read a motion file: .c3d, .tsv (Qualisys), .trc, or a .csv told apart by its first line
    (nsa's marker CSV -- AnimFace's too --, a Vicon Nexus or an OptiTrack Motive export;
    ``nsa.io.exports.csv_layout``). ``units`` overrides what the file says, ``default_units``
    applies to a file that says nothing."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".c3d":
        return read_c3d(path, units)
    if ext == ".tsv":
        return read_qualisys_tsv(path, units)
    if ext == ".trc":
        return _from_export(read_trc(_existing(path)), path, units, default_units)
    if ext == ".csv":
        layout = csv_layout(_existing(path))
        if layout == "vicon":
            return _from_export(read_vicon_csv(path), path, units, default_units)
        if layout == "motive":
            return _from_export(read_motive_csv(path), path, units, default_units)
        return read_marker_csv(path, units, default_units)
    raise InputError(f"unknown motion format {ext!r}; expected .c3d, .tsv, .trc or .csv", path=path)


def _existing(path: Path) -> Path:
    if not path.is_file():
        raise InputError("file not found", path=path)
    return path


def _from_export(export: Export, path: Path, units: str | None, default_units: str | None) -> Motion:
    """An export's markers in mm, the ``Subject:``/``Asset:`` prefix dropped as for a C3D."""
    said = [units or u or default_units or "" for u in export.units]
    if not all(said):
        raise InputError(f"the {export.layout} export states no length units; give them (mm, cm or m) in "
                         "the manifest's units column", path=path, field="units")
    scale = np.array([unit_scale(u, path) for u in said])
    return Motion(_without_subject(export.names), export.points * scale[None, :, None], export.fps, path,
                  ",".join(dict.fromkeys(u.lower() for u in said)))


def write_motion(path: str | Path, motion: Motion) -> Path:
    """Write a .c3d, .tsv or .csv marker file (atomically), chosen by the extension."""
    path = Path(path)
    ext = path.suffix.lower()
    writer = {".c3d": write_c3d, ".tsv": write_qualisys_tsv, ".csv": write_marker_csv}.get(ext)
    if writer is None:
        raise InputError(f"unknown motion format {ext!r}; expected .c3d, .tsv or .csv", path=path)
    return writer(path, motion)
