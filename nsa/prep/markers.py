"""Marker cleaning, from a file's marker layout to the frames the models see: map the layout
onto the canonical 30 (config/mappings/*.toml), fill skull markers from the skull's other
markers (rigidly), fill other short gaps by interpolation (long ones are an error), resample to
the model's frame rate. :func:`load_markers` is the whole import chain a take goes through;
reading the file itself is ``nsa.io.mocap``.
"""

from __future__ import annotations

import difflib
import logging
from dataclasses import dataclass, field, replace
from fractions import Fraction
from pathlib import Path

import numpy as np

from nsa.config import Field, MapOf, Table, load
from nsa.errors import InputError
from nsa.io.mocap import UNIT_SCALE, Motion, read_motion, unit_scale
from nsa.markers import MARKER_NAMES, RIGID_MARKERS
from nsa.paths import CONFIG_DIR
from nsa.prep.align import umeyama
from nsa.prep.pipeline import ALIGN_MODES

log = logging.getLogger(__name__)

MAPPINGS_DIR = CONFIG_DIR / "mappings"


@dataclass(frozen=True)
class MarkerMapping:
    """Canonical marker name -> the name it has in another layout (a config/mappings/*.toml)."""

    name: str
    markers: dict[str, str]
    units: str | None = None
    partial: bool = False
    path: Path | None = field(default=None, compare=False)
    align: str = "skull"  # "none": the capture is already in head space (no skull markers needed)


MAPPING_SCHEMA = Table({
    "name": Field(str),
    "units": Field(str, choices=tuple(UNIT_SCALE)),
    "partial": Field(bool, default=False),
    "align": Field(str, choices=ALIGN_MODES, default="skull"),
    "markers": MapOf(Field(str), keys=MARKER_NAMES, required=True),
})


def load_mapping(name_or_path: str | Path) -> MarkerMapping:
    """A mapping file: ``[markers] CANONICAL = "source name"``, optional ``units``, ``partial``,
    ``align`` (``"skull"``, the default: aligned per frame on the skull markers; ``"none"``: the
    takes are already in head space) (read by ``nsa.config``: an unknown key or marker name names
    the closest valid one)."""
    p = Path(name_or_path)
    if not p.suffix:
        p = MAPPINGS_DIR / f"{name_or_path}.toml"
    if not p.is_file():
        known = sorted(x.stem for x in MAPPINGS_DIR.glob("*.toml"))
        raise InputError(f"mapping not found; known mappings: {known}", path=p)
    doc = load(p, MAPPING_SCHEMA)
    markers = doc["markers"]
    if not markers:
        raise InputError("expected a [markers] table of CANONICAL = \"source\"", path=p, field="markers")
    if not doc["partial"] and set(markers) != set(MARKER_NAMES):
        missing = [n for n in MARKER_NAMES if n not in markers]
        raise InputError(f"maps no source to {missing} (set partial = true if intended)", path=p,
                         field="markers")
    return MarkerMapping(doc.get("name", p.stem), dict(markers), doc.get("units"), doc["partial"], p,
                         doc["align"])


def known_mappings() -> list[MarkerMapping]:
    return [load_mapping(p) for p in sorted(MAPPINGS_DIR.glob("*.toml"))]


def _lacking(mapping: MarkerMapping, have: set[str]) -> str:
    """The source names ``mapping`` needs that are not in ``have``, each with the file's closest
    name (a marker renamed or misspelt by the export: 'NoseTop' vs 'Nose_Top')."""
    absent = sorted(v for v in mapping.markers.values() if v not in have)
    extra = sorted(have - set(mapping.markers.values()))
    said = []
    for name in absent:
        close = difflib.get_close_matches(name, extra, n=1, cutoff=0.6) or \
            [x for x in extra if x.lower() == name.lower()]
        said.append(f"{name!r} (the file has {close[0]!r})" if close else repr(name))
    return ", ".join(said)


def _near_miss(have: set[str]) -> str:
    """A shipped complete mapping whose source names are nearly all in the file (all but at most
    a quarter): what it lacks, so a file with one marker renamed or left out of the export is told
    which layout it almost is, not which canonical markers it lacks."""
    best = None
    for m in known_mappings():
        if m.partial:
            continue
        n_absent = sum(v not in have for v in m.markers.values())
        if 0 < n_absent <= len(m.markers) // 4 and (best is None or n_absent < best[0]):
            best = (n_absent, m)
    if best is None:
        return ""
    m = best[1]
    return (f"; mapping {m.name!r} fits but for {_lacking(m, have)}: rename the column(s), or pass a copy of "
            f"{m.path} edited to your names (partial = true for fewer markers)")


def resolve_mapping(motion: Motion, mapping: MarkerMapping | None = None) -> MarkerMapping:
    """``mapping``, or for none: identity if the file has the canonical names, else the first
    complete mapping in config/mappings whose source names are all present, else, when the file
    names three or more canonical skull markers, the canonical markers it has (a reduced set)."""
    have = set(motion.names)
    if mapping is None:
        if set(MARKER_NAMES) <= have:
            mapping = MarkerMapping("canonical", {n: n for n in MARKER_NAMES})
        else:
            fits = [m for m in known_mappings() if not m.partial and set(m.markers.values()) <= have]
            if not fits and len(have & set(RIGID_MARKERS)) >= 3:
                mapping = MarkerMapping("canonical subset", {n: n for n in MARKER_NAMES if n in have}, partial=True)
                log.info("%s: %d of the 30 canonical markers (no %s)", motion.path, len(mapping.markers),
                         ", ".join(n for n in MARKER_NAMES if n not in have))
                return mapping
            if not fits:
                missing = [n for n in MARKER_NAMES if n not in have]
                # EMA sensors' NAME_x/_y/_z columns read as markers too: say how to read them as tracks
                tracks = (" (or, if its columns are tracks -- EMA sensors, blendshape weights -- set the "
                          "manifest's kind column to tracks or add a '# kind: tracks' line)"
                          if motion.path is not None and motion.path.suffix.lower() == ".csv" else "")
                if have & set(MARKER_NAMES):  # canonical names but < 3 skull markers: a head-space capture?
                    tracks += ("; canonical names with fewer than 3 skull markers need a mapping with "
                               "partial = true, and align = \"none\" if the takes are already in head space")
                near = _near_miss(have)
                if near:  # a known layout with a marker renamed or absent: say that, first
                    raise InputError(f"no mapping in {MAPPINGS_DIR} fits the file's markers{near}", path=motion.path)
                raise InputError(f"markers {missing[:6]}{'...' if len(missing) > 6 else ''} are missing "
                                 f"and no mapping in {MAPPINGS_DIR} fits the file's {sorted(have)[:6]}"
                                 f"{'...' if len(have) > 6 else ''}; pass a mapping file (the manifest's "
                                 f"mapping column){tracks}", path=motion.path)
            mapping = fits[0]
            log.info("%s: using marker mapping %r", motion.path, mapping.name)
    return mapping


def apply_mapping(motion: Motion, mapping: MarkerMapping | None = None) -> Motion:
    """Rename and reorder ``motion``'s markers into canonical order (see :func:`resolve_mapping`)."""
    have = set(motion.names)
    mapping = resolve_mapping(motion, mapping)
    if any(v not in have for v in mapping.markers.values()):
        raise InputError(f"mapping {mapping.name!r} needs markers that the file lacks: {_lacking(mapping, have)}",
                         path=motion.path)
    order = [n for n in MARKER_NAMES if n in mapping.markers]
    idx = [motion.names.index(mapping.markers[n]) for n in order]
    return replace(motion, names=tuple(order), points=motion.points[:, idx])


def fill_gaps(motion: Motion, max_gap_frames: int, source_names: dict[str, str] | None = None) -> Motion:
    """Linearly interpolate runs of missing frames up to ``max_gap_frames``; longer runs, and a
    marker never seen, are an InputError naming the marker and the frames (and, given
    ``source_names`` -- a mapping's canonical -> file names -- the name the file gives it, the one
    its owner knows)."""
    pts = motion.points.copy()
    t = np.arange(pts.shape[0])
    for j, name in enumerate(motion.names):
        bad = np.isnan(pts[:, j]).any(axis=1)
        if not bad.any():
            continue
        source = (source_names or {}).get(name, name)
        label = name if source == name else f"{name} ({source!r} in the file)"
        if bad.all():
            raise InputError(f"marker {label} has no valid samples (all NaN)", path=motion.path, field=name)
        edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        longest = int(np.argmax(ends - starts))
        if ends[longest] - starts[longest] > max_gap_frames:
            raise InputError(f"marker {label} is missing for {ends[longest] - starts[longest]} frames "
                             f"({starts[longest]}..{ends[longest] - 1}); at most {max_gap_frames} "
                             f"are interpolated", path=motion.path, field=name)
        good = ~bad
        for a in range(3):
            pts[bad, j, a] = np.interp(t[bad], t[good], pts[good, j, a])
    return replace(motion, points=pts)


def fill_rigid_gaps(motion: Motion, rigid: tuple[str, ...] = RIGID_MARKERS) -> Motion:
    """Fill skull markers lost in a frame from the ones still seen (at least three): the rigid
    transform of the visible ones from the nearest complete frame carries the lost ones along.

    Linear interpolation of a skull marker during a fast head movement (a sneeze's jerk) puts it
    millimetres off and tilts the whole alignment; the skull's own rigidity does not.
    """
    idx = [motion.names.index(n) for n in rigid if n in motion.names]
    if len(idx) < 4:
        return motion
    pts = motion.points.copy()
    P = pts[:, idx]
    seen = ~np.isnan(P).any(axis=2)
    complete = np.flatnonzero(seen.all(axis=1))
    todo = np.flatnonzero(~seen.all(axis=1) & (seen.sum(axis=1) >= 3))
    if complete.size == 0 or todo.size == 0:
        return motion
    for t in todo:
        c = complete[np.argmin(np.abs(complete - t))]
        vis = seen[t]
        _, R, tr = umeyama(P[c, vis], P[t, vis], with_scale=False)
        P[t, ~vis] = P[c, ~vis] @ R.T + tr
    pts[:, idx] = P
    return replace(motion, points=pts)


def resample_frames(x: np.ndarray, fps_from: float, fps_to: float) -> np.ndarray:
    """Resample a (T, ...) array along time with scipy's polyphase filter.

    Frame k of the output is at time k / fps_to; frames past the last input time are dropped.
    Each end is extended by its odd reflection (which continues the position and its slope), so
    the filter does not ring towards zero or bend the trajectory at the ends.
    """
    if abs(fps_from - fps_to) < 1e-9:
        return np.asarray(x, dtype=np.float64)
    ratio = Fraction(fps_to / fps_from).limit_denominator(1000)
    up, down = ratio.numerator, ratio.denominator
    n = x.shape[0]
    if n < 2:
        raise InputError(f"need at least 2 frames to resample, got {n}")
    n_out = int(np.floor((n - 1) * fps_to / fps_from + 1e-9)) + 1
    flat = np.asarray(x, dtype=np.float64).reshape(n, -1)
    pad = min(n - 1, 10 * max(up, down))
    pad = (pad // down) * down  # whole output frames, so the crop below lands on k / fps_to
    if pad:
        flat = np.concatenate([2 * flat[:1] - flat[pad:0:-1], flat, 2 * flat[-1:] - flat[-2:-pad - 2:-1]])
    from scipy.signal import resample_poly  # ~0.5 s to import: only a resampling caller pays

    y = resample_poly(flat, up, down, axis=0, padtype="line")
    skip = pad * up // down
    return y[skip: skip + n_out].reshape((n_out,) + x.shape[1:])


def load_markers(path: str | Path, fps: float = 60, units: str | None = None,
                 mapping: str | Path | MarkerMapping | None = None, max_gap_s: float = 0.25) -> Motion:
    """The import chain: read -> canonical layout -> fill gaps (<= ``max_gap_s``) -> resample to ``fps``
    (``source_fps``: the file's own rate).

    A partial mapping (EMA sensors, a reduced marker set) returns only the markers it maps.
    """
    m = mapping if isinstance(mapping, MarkerMapping) or mapping is None else load_mapping(mapping)
    motion = read_motion(path, units)
    m = resolve_mapping(motion, m)
    said = f"declared {motion.source_units or m.units}" if motion.source_units or m.units else \
        "the file, the manifest and the mapping declare none, so mm"
    if not motion.source_units:
        # A CSV that does not say: the layout's mapping file knows its capture system's units.
        declared = m.units or "mm"
        motion = replace(motion, points=motion.points * unit_scale(declared, motion.path),
                         source_units=declared.lower())
    motion = apply_mapping(motion, m)
    motion = fill_rigid_gaps(motion)
    motion = fill_gaps(motion, max(1, int(round(max_gap_s * motion.fps))), m.markers)
    pts = resample_frames(motion.points, motion.fps, fps)
    if motion.names == MARKER_NAMES and pts.size:
        # One frame's face, forehead to chin (~150 mm on the canonical face), not the take's whole
        # range: head travel in the capture volume would let a face in cm (15 units) pass as mm.
        size, low, high, what = float(np.median(np.ptp(pts, axis=1).max(axis=1))), 60.0, 600.0, "the face measures"
    else:
        size, low, high, what = (float(np.nanmax(np.ptp(pts.reshape(-1, 3), axis=0))) if pts.size else 0.0,
                                 20.0, 1000.0, "markers span")
    if not low <= size <= high:
        log.warning("%s: %s %.1f mm, implausible for a face; are the units right (%s)? Set them with a "
                    "'# units: cm' line, the manifest's units column or the mapping's units", path, what, size, said)
    return replace(motion, points=pts, fps=float(fps), source_fps=motion.fps, align=m.align)
