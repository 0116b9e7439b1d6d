"""A data set on disk: a folder with ``manifest.csv`` listing takes (audio + motion files).

The synthetic corpus and a user's own capture are read the same way::

    take_id,performer,sex,action,take,audio,motion,fps,units,mapping
    P01_laugh_01,P01,F,laugh,1,audio/P01_laugh_01.wav,motion/P01_laugh_01.c3d,60,,

Required columns: performer, action, audio, motion. Paths are relative to the folder. ``units``
and ``mapping`` (a config/mappings name or a path) are only needed for files that do not say.
``kind`` (``markers`` or ``tracks``; default: what the file declares in a ``# kind:`` line, else
markers) and ``channels`` (a tracks take's columns: space-separated names or patterns such as
``*_x *_y *_z``; default all) describe tracks takes: named channels in their own units.

``audio = c3d:CHANNEL`` takes the audio from the take's motion C3D: the analog channel of that
label (a voice recorded into the mocap system's analog board), synchronous with the markers
(:func:`load_take_audio`).

``offset_s`` (default 0) syncs audio and motion captured from different start instants: **the
motion starts ``offset_s`` seconds after the audio** (negative: before it). It is applied before
the two are trimmed to a common length, to the audio sample (:func:`apply_offset`).

A marker take holds the canonical markers its file (or mapping) gives: all 30 or a subset; every
take of a set must have the same ones (``nsa.prep.pipeline.take_markers``).
"""

from __future__ import annotations

import collections
import csv
import difflib
import io
import json
import logging
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nsa.errors import InputError
from nsa.features import frame_count, samples_for_frames
from nsa.io.atomic import write_text
from nsa.io.audio import CLIP_WARN_FRACTION, Audio, load_audio, load_c3d_audio
from nsa.io.mocap import declared_kind
from nsa.markers import ACTIONS, MARKER_NAMES
from nsa.prep.markers import load_markers
from nsa.prep.pipeline import take_markers
from nsa.prep.tracks import load_tracks

log = logging.getLogger(__name__)

MANIFEST = "manifest.csv"
COLUMNS = ("take_id", "performer", "sex", "action", "take", "audio", "motion", "fps", "units", "mapping")
TRACKS_COLUMNS = ("kind", "channels")  # written only when a take has them (corpus manifests stay as they were)
OFFSET_COLUMNS = ("offset_s",)  # likewise
KINDS = ("markers", "tracks")
REQUIRED = ("performer", "action", "audio", "motion")


@dataclass(frozen=True)
class TakeRecord:
    """One manifest row; paths are absolute."""

    take_id: str
    performer: str
    sex: str
    action: str
    take: int
    audio: Path
    motion: Path
    fps: float | None = None
    units: str | None = None
    mapping: str | None = None
    kind: str | None = None
    channels: str | None = None
    offset_s: float = 0.0  # the motion starts this long after the audio
    audio_channel: str | None = None  # manifest audio = c3d:NAME: that analog channel of the motion C3D (``audio``)


@dataclass(frozen=True)
class TakeData:
    """A loaded take: mono float32 ``audio`` at ``sr`` and ``markers`` (T, M, 3) mm at ``fps`` (the
    ``marker_names``: the canonical 30 or the subset the file gives, in canonical order), with the
    audio trimmed to exactly ``T`` motion frames (``samples_for_frames(T, sr, fps)``).

    A tracks take (``channels`` named) holds its channels as ``markers`` (T, C, 1): C one-dimensional
    points in the channels' own units (``nsa.prep.tracks``); ``tracks`` is the (T, C) view."""

    record: TakeRecord
    audio: np.ndarray
    sr: int
    markers: np.ndarray
    fps: float
    channels: tuple[str, ...] = ()
    clipped_fraction: float = 0.0  # of the audio file's samples at full scale (nsa.io.audio)
    source_fps: float | None = None  # the motion file's own rate (resampled to ``fps``)
    marker_names: tuple[str, ...] = MARKER_NAMES
    align: str = "skull"  # "none": the capture mapping says the markers are already in head space

    @property
    def rate_disagrees(self) -> bool:
        """The manifest's ``fps`` (informational) is not the motion file's own rate, the one used:
        a wrong export setting or a wrong manifest."""
        declared, own = self.record.fps, self.source_fps
        return declared is not None and own is not None and abs(own - declared) > 0.01 * declared

    @property
    def kind(self) -> str:
        return "tracks" if self.channels else "markers"

    @property
    def tracks(self) -> np.ndarray:
        return self.markers[:, :, 0]

    @property
    def performer(self) -> str:
        return self.record.performer

    @property
    def action(self) -> str:
        return self.record.action

    @property
    def take_id(self) -> str:
        return self.record.take_id

    @property
    def n_frames(self) -> int:
        return int(self.markers.shape[0])


def common_length(t_audio: int, t_motion: int, fps: float, tolerance_s: float = 0.1,
                  path: str | Path | None = None, field: str | None = None) -> int:
    """The frames audio and motion share; a difference above ``tolerance_s`` is an InputError
    naming both lengths (a take cut short, or audio from another take)."""
    if abs(t_audio - t_motion) > tolerance_s * fps:
        raise InputError(f"audio covers {t_audio} frames ({t_audio / fps:.3f} s) but motion has "
                         f"{t_motion} frames at {fps:g} fps; they differ by more than {tolerance_s} s",
                         path=path, field=field)
    return min(t_audio, t_motion)


def apply_offset(samples: np.ndarray, sr: int, frames: np.ndarray, fps: float, offset_s: float,
                 path: str | Path | None = None, field: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Audio ``samples`` and motion ``frames`` (T, ...) cut so that both start at the same instant,
    the motion having started ``offset_s`` after the audio (negative: before it).

    Sub-frame, without filtering the motion: a positive offset drops its length of audio; a
    negative one drops the whole motion frames recorded before the audio started, rounded up,
    and the audio up to the first kept frame. Either way the cut is exact to one audio sample.
    An offset as long as the audio (or, negative, the motion) is an InputError naming both."""
    if offset_s >= 0:
        if offset_s >= samples.size / sr:
            raise InputError(f"{offset_s:g} s is not shorter than the audio ({samples.size / sr:.3f} s)",
                             path=path, field=field)
        return samples[int(round(offset_s * sr)):], frames
    skip = int(np.ceil(-offset_s * fps - 1e-9))
    if skip >= len(frames):
        raise InputError(f"{offset_s:g} s: the motion ({len(frames) / fps:.3f} s) ends before the "
                         "audio starts", path=path, field=field)
    return samples[int(round((skip / fps + offset_s) * sr)):], frames[skip:]


C3D_AUDIO = "c3d:"  # the manifest's audio column: c3d:CHANNEL


def load_take_audio(record: TakeRecord, sr: int = 48000, *, warn_clipping: bool = True) -> Audio:
    """A take's audio at ``sr``: its audio file (``nsa.io.audio.load_audio``), or with ``audio =
    c3d:CHANNEL`` that analog channel of the motion C3D relative to the board's full scale
    (``nsa.io.audio.load_c3d_audio``), resampled from ANALOG:RATE. The C3D's analog board samples in
    step with its frames, so no offset is implied."""
    if record.audio_channel is None:
        return load_audio(record.audio, sr, warn_clipping=warn_clipping)
    return load_c3d_audio(record.motion, record.audio_channel, sr, field=f"take {record.take_id}: audio",
                          warn_clipping=warn_clipping)


def load_take(record: TakeRecord, fps: float = 60, sr: int = 48000, tolerance_s: float = 0.1,
              max_gap_s: float = 0.25, warn_clipping: bool = True) -> TakeData:
    """Load, import, sync (``record.offset_s``) and trim a take so audio and motion cover the
    same ``T`` frames.

    A length difference above ``tolerance_s`` (after the offset) is an InputError naming both
    lengths. ``warn_clipping``: warn about this file's clipped audio and a manifest ``fps`` its
    motion file does not have (``Dataset.load_takes`` says both once for the set instead).
    """
    audio = load_take_audio(record, sr, warn_clipping=warn_clipping)
    names: tuple[str, ...] = MARKER_NAMES
    align = "skull"
    if take_kind(record) == "tracks":
        tracks = load_tracks(record.motion, fps=fps, max_gap_s=max_gap_s,
                             channels=record.channels.split() if record.channels else None)
        frames, channels, source_fps = tracks.values[:, :, None], tracks.names, tracks.source_fps
    else:
        motion = load_markers(record.motion, fps=fps, units=record.units, mapping=record.mapping,
                              max_gap_s=max_gap_s)
        frames, channels, source_fps, names = motion.points, (), motion.source_fps, motion.names
        align = motion.align
    samples, same_duration = audio.samples, False
    if record.offset_s:
        # Two recorders started offset_s apart either stopped together (their lengths agree once
        # synced) or ran for the same time (the files' lengths agree): either is a consistent take.
        same_duration = abs(frame_count(samples.size, sr, fps) - len(frames)) <= tolerance_s * fps
        samples, frames = apply_offset(samples, sr, frames, fps, record.offset_s,
                                       path=record.audio, field=f"take {record.take_id}: offset_s")
    n_audio = frame_count(samples.size, sr, fps)
    n = min(n_audio, len(frames)) if same_duration else \
        common_length(n_audio, len(frames), fps, tolerance_s, path=record.motion, field=record.take_id)
    take = TakeData(record, samples[: samples_for_frames(n, sr, fps)], sr, frames[:n], float(fps), channels,
                    audio.clipped_fraction, source_fps, names, align)
    if warn_clipping and take.rate_disagrees:
        log.warning("%s: the manifest says %g fps but the file is at %g fps; the file's rate is used",
                    record.motion, record.fps, take.source_fps)
    return take


def take_kind(record: TakeRecord) -> str:
    """``markers`` or ``tracks``: the manifest's ``kind``, else what the motion file declares."""
    if record.kind:
        return record.kind
    return "tracks" if record.motion.suffix.lower() == ".csv" and declared_kind(record.motion) == "tracks" \
        else "markers"


def derived_take_ids(rows: Sequence[dict[str, str | None]]) -> list[str]:
    """The take id of each manifest row that gives none: the motion file's stem, or, where
    stems repeat (``P01/laugh_1.c3d``, ``P02/laugh_1.c3d``), the motion path relative to the
    folders all motion files share, without suffix, its parts joined by ``_`` (``P01_laugh_1``)."""
    motions = [Path((r.get("motion") or "").strip()) for r in rows]
    stems = [m.stem for m in motions]
    counts = collections.Counter(s for s, r in zip(stems, rows) if not (r.get("take_id") or "").strip())
    common = 0
    parts = [m.with_suffix("").parts for m in motions]
    while all(len(p) > common + 1 for p in parts) and len({p[common] for p in parts}) == 1:
        common += 1
    return [s if counts[s] == 1 else "_".join(p[common:]) for s, p in zip(stems, parts)]


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise InputError(f"not UTF-8 text (byte {e.start}: {e.reason})", path=path) from e


def _mapping(value: str, folder: Path) -> str | None:
    """A manifest's ``mapping``: a config/mappings name as it is; a file (``vx.toml``, ``maps/vx.toml``)
    relative to the data set folder, as the audio and motion paths are."""
    if not value:
        return None
    return str((folder / value).resolve()) if Path(value).suffix else value


def _warn_unknown_actions(takes: Sequence[TakeRecord], manifest: Path) -> None:
    """Warn about an action label that looks like one of ``ACTIONS`` but is not (``Laugh``,
    ``laughing``): replay's and live's classifier choose among ``ACTIONS`` only, so the models of
    such a label would never be animated. Other labels (``speech``) are left alone."""
    counts = collections.Counter(t.action for t in takes)
    for action, n in counts.items():
        if action in ACTIONS:
            continue
        close = difflib.get_close_matches(action.lower(), ACTIONS, n=1, cutoff=0.6)
        if close:
            log.warning("%s: action %r (%d take(s)) is not one of %s (labels are matched exactly), so "
                        "replay and live never choose its models; did you mean %r?", manifest, action, n,
                        ", ".join(ACTIONS), close[0])


class Dataset:
    """The takes of a data set folder. ``Dataset.load(folder)``; ``.takes``; ``.load_take(rec)``."""

    def __init__(self, folder: Path, takes: Sequence[TakeRecord], meta: dict | None = None):
        self.folder = folder
        self.takes: tuple[TakeRecord, ...] = tuple(takes)
        self.meta = meta or {}

    @classmethod
    def load(cls, folder: str | Path) -> Dataset:
        folder = Path(folder)
        manifest = folder if folder.name == MANIFEST else folder / MANIFEST
        folder = manifest.parent
        if not manifest.is_file():
            raise InputError(f"no {MANIFEST}; a data set is a folder with a manifest (see docs/CORPUS.md)",
                             path=folder)
        try:
            reader = csv.DictReader(io.StringIO(_read_text(manifest)))
            # "performer, action, ..." (a space after each comma) and "Performer" are the same columns
            header = [(h or "").strip().lower() for h in reader.fieldnames or ()]
            twice = sorted({h for h in header if h and header.count(h) > 1})
            if twice:
                raise InputError(f"column(s) {twice} appear more than once (names are matched without case "
                                 "or surrounding spaces)", path=manifest)
            reader.fieldnames = header
            rows = []
            for row in reader:
                extra = row.pop(None, None) or []
                if any(str(c).strip() for c in extra):  # cells past the header's columns would be dropped unread
                    raise InputError(f"line {reader.line_num} has {len(header) + len(extra)} fields, the header "
                                     f"{len(header)}; an unquoted comma in a cell? (channels are separated by "
                                     "spaces: 'TR_x TB_x'; quote a path that holds a comma)", path=manifest)
                rows.append(row)
        except csv.Error as e:
            raise InputError(f"not a readable CSV ({e})", path=manifest) from e
        if not rows:
            raise InputError("manifest lists no takes", path=manifest)
        absent = [c for c in REQUIRED if c not in rows[0]]
        if absent:
            raise InputError(f"missing column(s) {absent}; expected {', '.join(COLUMNS)}; the header has "
                             f"{[h for h in header if h]}", path=manifest)
        for i, r in enumerate(rows, 2):
            for k in REQUIRED:
                if not (r.get(k) or "").strip():
                    raise InputError(f"line {i}: empty {k}", path=manifest, field=k)
        takes, seen = [], set()
        derived = derived_take_ids(rows)
        for i, r in enumerate(rows, 2):
            get = lambda k: (r.get(k) or "").strip()  # noqa: E731
            tid = get("take_id") or derived[i - 2]
            if tid in seen:
                raise InputError(f"line {i}: duplicate take_id {tid!r}", path=manifest, field="take_id")
            seen.add(tid)
            try:
                take = int(get("take") or 0)
                fps = float(get("fps")) if get("fps") else None
                motion = (folder / get("motion")).resolve()
                channel = get("audio")[len(C3D_AUDIO):].strip() if get("audio").lower().startswith(C3D_AUDIO) \
                    else None
                audio = motion if channel is not None else (folder / get("audio")).resolve()
            except ValueError as e:  # also a NUL byte in a path
                raise InputError(f"line {i}: {e}", path=manifest) from e
            if channel is not None and (not channel or motion.suffix.lower() != ".c3d"):
                raise InputError(f"line {i} ({tid}): audio = {get('audio')!r} " + (
                    "names no channel; expected c3d:CHANNEL, an analog label of the motion C3D" if not channel
                    else f"reads a C3D's analog channel, but the motion file is {motion.suffix or 'no'} "
                         f"{motion.name!r}, not a .c3d"), path=manifest, field="audio")
            if fps is not None and not (np.isfinite(fps) and fps > 0):
                raise InputError(f"line {i}: fps must be a positive number, got {get('fps')!r}",
                                 path=manifest, field="fps")
            try:
                offset_s = float(get("offset_s") or 0)
            except ValueError:
                offset_s = float("nan")
            if not np.isfinite(offset_s):
                raise InputError(f"line {i} ({tid}): offset_s must be a number of seconds (the motion starts "
                                 f"that long after the audio), got {get('offset_s')!r}", path=manifest,
                                 field="offset_s")
            kind = get("kind").lower() or None
            if kind is not None and kind not in KINDS:
                raise InputError(f"line {i}: kind must be one of {', '.join(KINDS)}, got {get('kind')!r}",
                                 path=manifest, field="kind")
            takes.append(TakeRecord(tid, get("performer"), get("sex").upper(), get("action"), take,
                                    audio, motion, fps, get("units") or None, _mapping(get("mapping"), folder),
                                    kind, get("channels") or None, offset_s, channel))
        _warn_unknown_actions(takes, manifest)
        meta_path = folder / "corpus.json"
        meta = {}
        if meta_path.is_file():
            try:
                meta = json.loads(_read_text(meta_path))
            except json.JSONDecodeError as e:
                raise InputError(f"not valid JSON ({e})", path=meta_path) from e
            if not isinstance(meta, dict):
                raise InputError("expected a JSON object", path=meta_path)
        return cls(folder, takes, meta)

    def __len__(self) -> int:
        return len(self.takes)

    def __iter__(self) -> Iterator[TakeRecord]:
        return iter(self.takes)

    @property
    def performers(self) -> list[str]:
        return sorted({t.performer for t in self.takes})

    @property
    def actions(self) -> list[str]:
        return sorted({t.action for t in self.takes})

    def sex_of(self, performer: str) -> str:
        return next(t.sex for t in self.takes if t.performer == performer)

    def select(self, performers: Iterable[str] | None = None, actions: Iterable[str] | None = None,
               sex: str | None = None) -> list[TakeRecord]:
        ps = None if performers is None else set(performers)
        acts = None if actions is None else set(actions)
        return [t for t in self.takes if (ps is None or t.performer in ps)
                and (acts is None or t.action in acts) and (sex is None or t.sex == sex.upper())]

    def get(self, take_id: str) -> TakeRecord:
        for t in self.takes:
            if t.take_id == take_id:
                return t
        close = difflib.get_close_matches(take_id, [t.take_id for t in self.takes], n=3)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise InputError(f"no take {take_id!r} in the manifest{hint}", path=self.folder / MANIFEST)

    def load_take(self, record: TakeRecord | str, **kw) -> TakeData:
        return load_take(self.get(record) if isinstance(record, str) else record, **kw)

    def load_takes(self, records: Iterable[TakeRecord] | None = None, **kw) -> list[TakeData]:
        """Every take (or ``records``); clipped audio is reported in one warning for the set, not
        one per file (the default corpus's channel model clips some takes on purpose). Marker takes
        with other markers than the first take's are an InputError naming the first that differs."""
        takes = [load_take(r, warn_clipping=False, **kw) for r in (self.takes if records is None else records)]
        marker_takes = [t for t in takes if t.kind == "markers"]
        if marker_takes:
            take_markers(marker_takes, path=self.folder / MANIFEST)
        clipped = [t for t in takes if t.clipped_fraction >= CLIP_WARN_FRACTION]
        if clipped:
            worst = max(clipped, key=lambda t: t.clipped_fraction)
            log.warning("%s: %d of %d takes have clipped audio (at full scale; the most, %s, %.3g%% of its "
                        "samples); their features may be distorted", self.folder, len(clipped), len(takes),
                        worst.record.take_id, 100 * worst.clipped_fraction)
        off = [t for t in takes if t.rate_disagrees]
        if off:
            log.warning("%s: %d of %d takes' motion files are not at the manifest's fps (e.g. %s: manifest %g, "
                        "file %g fps); the files' rates are used", self.folder, len(off), len(takes),
                        off[0].record.take_id, off[0].record.fps, off[0].source_fps)
        return takes


def write_manifest(folder: str | Path, records: Sequence[TakeRecord]) -> Path:
    """Write ``manifest.csv`` (paths relative to ``folder``) atomically."""
    folder = Path(folder).resolve()
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    extra = any(r.kind or r.channels for r in records)
    offsets = any(r.offset_s for r in records)
    w.writerow(COLUMNS + (TRACKS_COLUMNS if extra else ()) + (OFFSET_COLUMNS if offsets else ()))
    for r in records:
        w.writerow([r.take_id, r.performer, r.sex, r.action, r.take,
                    f"{C3D_AUDIO}{r.audio_channel}" if r.audio_channel is not None
                    else Path(r.audio).resolve().relative_to(folder).as_posix(),
                    Path(r.motion).resolve().relative_to(folder).as_posix(),
                    "" if r.fps is None else f"{r.fps:g}", r.units or "", r.mapping or ""]
                   + ([r.kind or "", r.channels or ""] if extra else [])
                   + ([repr(r.offset_s)] if offsets else []))
    path = folder / MANIFEST
    write_text(path, buf.getvalue())
    return path


def resolve_take(spec: str | Path, data: str | Path | None = None) -> tuple[Dataset, TakeRecord]:
    """A take named on the command line: an id with ``data``, ``FOLDER/TAKE_ID``, or the path of
    a take's audio or motion file inside a data set folder."""
    spec = Path(spec)
    if data is not None:
        ds = Dataset.load(data)
        return ds, ds.get(spec.name if not spec.is_file() else spec.stem)
    if (spec.parent / MANIFEST).is_file() and not spec.is_file():
        ds = Dataset.load(spec.parent)
        return ds, ds.get(spec.name)
    if spec.is_file():
        target = spec.resolve()
        for folder in target.parents:
            if (folder / MANIFEST).is_file():
                ds = Dataset.load(folder)
                for t in ds.takes:
                    if target in (t.audio, t.motion):
                        return ds, t
                raise InputError(f"file is not listed in {folder / MANIFEST}", path=spec)
    raise InputError("not a take: expected TAKE_ID with --data, FOLDER/TAKE_ID, or a take's "
                     "WAV/C3D inside a data set folder", path=spec)
