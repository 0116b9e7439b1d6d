"""A C3D file's structure, checked before ezc3d reads it.

ezc3d (1.7) trusts the file: a damaged header or parameter section crashes the process
(segmentation fault, found by fuzzing), and a file cut short loads silently as fewer frames (a C3D
cut in half played 65 of 133 frames). :func:`check_c3d` parses the header block and walks the
parameter section with every offset and size bounds-checked, then compares the frames the file
promises with the bytes it holds. Anything inconsistent is an InputError naming the file and the
field; only a file that passes is handed to ezc3d.

Format (C3D.org, "The C3D File Format User Guide"): block 1 is the header (16-bit words: number of
points, analog samples per frame, first and last frame, scale factor (negative: float data),
data start block, frame rate); the parameter section starts at the block named by byte 1 and
holds groups and parameters (name length, group id, name, offset to the next entry, then for a
parameter: type, dimensions, data). Integers are little-endian for Intel and DEC files,
big-endian for MIPS; DEC floats are VAX F-floats.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nsa.errors import InputError

BLOCK = 512
_PROCESSORS = {84: "intel", 85: "dec", 86: "mips"}
_TYPE_SIZE = {-1: 1, 1: 1, 2: 2, 4: 4}
MAX_FRAMES = 10_000_000  # over 46 hours at 60 fps: anything larger is a damaged header


@dataclass(frozen=True)
class C3DLayout:
    """What the header and the POINT/ANALOG parameters promise."""

    processor: str
    points: int
    analog_per_frame: int
    frames: int
    frames_present: int
    float_data: bool
    data_start: int
    rate: float
    labels: int
    parameters: dict[str, tuple[int, tuple[int, ...], bytes]] = field(repr=False, default_factory=dict)


def _float(raw: bytes, processor: str) -> float:
    if processor == "mips":
        return struct.unpack(">f", raw)[0]
    if processor == "dec":  # VAX F-float: 16-bit halves swapped, exponent bias 2 higher
        return struct.unpack("<f", raw[2:4] + raw[0:2])[0] / 4.0
    return struct.unpack("<f", raw)[0]


def _description(buf: bytes, at: int, end: int, name: str, path: Path) -> None:
    """An entry's description: a length byte and that many characters, inside the entry. ezc3d
    reads the length as a signed byte, and a negative one crashes it."""
    if at + 1 > end:
        raise InputError(f"entry {name!r} is cut short (no description length)", path=path,
                         field="parameters")
    n = struct.unpack("b", buf[at:at + 1])[0]
    if n < 0 or at + 1 + n > end:
        raise InputError(f"entry {name!r}: description of {n} characters does not fit the entry",
                         path=path, field="parameters")


def _parameters(buf: bytes, start: int, end: int, endian: str, path: Path) -> dict[str, tuple[int, tuple[int, ...], bytes]]:
    """``{"GROUP:NAME": (type, dims, data bytes)}`` of the parameter section in ``buf[start:end]``."""
    groups: dict[int, str] = {}
    raw: list[tuple[int, str, int, tuple[int, ...], bytes]] = []
    pos = start
    seen = 0
    while pos + 2 <= end:
        n_chars = abs(struct.unpack("b", buf[pos:pos + 1])[0])
        gid = struct.unpack("b", buf[pos + 1:pos + 2])[0]
        if n_chars == 0:
            break
        name_end = pos + 2 + n_chars
        if name_end + 2 > end:
            raise InputError(f"parameter entry at byte {pos} runs past the parameter section",
                             path=path, field="parameters")
        name = buf[pos + 2:name_end].decode("ascii", errors="replace").strip().upper()
        (offset,) = struct.unpack(endian + "h", buf[name_end:name_end + 2])
        body = name_end + 2
        nxt = name_end + offset if offset > 0 else end
        if offset < 0 or nxt > end:
            raise InputError(f"parameter {name!r}: offset to the next entry ({offset}) leaves the "
                             "parameter section", path=path, field="parameters")
        if gid < 0:
            _description(buf, body, nxt, name, path)
            if -gid in groups:
                raise InputError(f"group id {-gid} is defined twice ({groups[-gid]!r}, {name!r})",
                                 path=path, field="parameters")
            groups[-gid] = name
        elif gid > 0:
            if body + 2 > nxt:
                raise InputError(f"parameter {name!r} is cut short", path=path, field="parameters")
            ptype, ndims = struct.unpack("bB", buf[body:body + 2])
            if ptype not in _TYPE_SIZE:
                raise InputError(f"parameter {name!r} has type {ptype}; expected -1, 1, 2 or 4",
                                 path=path, field="parameters")
            dims = tuple(buf[body + 2:body + 2 + ndims])
            size = _TYPE_SIZE[ptype] * int(np.prod(dims, dtype=np.int64)) if ndims else _TYPE_SIZE[ptype]
            data_at = body + 2 + ndims
            if ndims > 7 or data_at + size > nxt:
                raise InputError(f"parameter {name!r}: {ndims} dimensions {list(dims)} of "
                                 f"{_TYPE_SIZE[ptype]}-byte values do not fit its entry",
                                 path=path, field="parameters")
            _description(buf, data_at + size, nxt, name, path)
            raw.append((gid, name, ptype, dims, buf[data_at:data_at + size]))
        else:
            raise InputError(f"entry {name!r} has group id 0", path=path, field="parameters")
        seen += 1
        if offset == 0 or seen > 10_000:
            break
        pos = nxt
    params: dict[str, tuple[int, tuple[int, ...], bytes]] = {}
    for gid, name, ptype, dims, data in raw:
        if gid not in groups:
            raise InputError(f"parameter {name!r} belongs to group {gid}, which is not defined",
                             path=path, field="parameters")
        params[f"{groups[gid]}:{name}"] = (ptype, dims, data)
    return params


def _int_param(params: dict, key: str, endian: str, processor: str) -> int | None:
    if key not in params:
        return None
    ptype, _, data = params[key]
    if ptype == 2 and len(data) >= 2:
        return struct.unpack(endian + "H", data[:2])[0]
    if ptype == 4 and len(data) >= 4:
        v = _float(data[:4], processor)
        return int(v) if np.isfinite(v) and 0 <= v < 2**31 else -1
    if ptype == 1 and data:
        return data[0]
    return -1


# Read by ezc3d as one value (``value[0]``): an empty one crashes it.
_SCALARS = ("POINT:USED", "POINT:SCALE", "POINT:RATE", "POINT:DATA_START", "POINT:FRAMES", "ANALOG:USED",
            "ANALOG:GEN_SCALE", "ANALOG:RATE", "FORCE_PLATFORM:USED", "ROTATION:USED", "ROTATION:DATA_START",
            "ROTATION:RATE", "ROTATION:RATIO")
# Arrays ezc3d indexes by channel or plate: their last dimension must cover ``USED``.
_PER_USED = {"ANALOG:USED": ("ANALOG:SCALE", "ANALOG:OFFSET", "ANALOG:LABELS", "ANALOG:UNITS"),
             "FORCE_PLATFORM:USED": ("FORCE_PLATFORM:TYPE", "FORCE_PLATFORM:CORNERS", "FORCE_PLATFORM:ORIGIN",
                                     "FORCE_PLATFORM:CHANNEL")}


def _check_parameter_shapes(params: dict, endian: str, processor: str, size: int, path: Path) -> None:
    for key in _SCALARS:
        if key in params:
            ptype, dims, data = params[key]
            if ptype == -1 or not data:
                raise InputError("expected one number, got " + ("text" if ptype == -1 else "no value"),
                                 path=path, field=key)
    for used_key, arrays in _PER_USED.items():
        used = _int_param(params, used_key, endian, processor) or 0
        for key in arrays if used else ():
            ptype, dims, _ = params.get(key, (0, (0,), b""))
            # a number with no dimensions is one value: ezc3d writes one channel's SCALE so
            n = 1 if ptype != -1 and key in params and not dims else (dims[-1] if dims else 0)
            if n < used:
                raise InputError(f"{used_key} is {used} but {key} has dimensions {list(dims)}",
                                 path=path, field=key)
    if (_int_param(params, "ROTATION:USED", endian, processor) or 0) > 0:
        start = _int_param(params, "ROTATION:DATA_START", endian, processor) or 0
        if start < 2 or (start - 1) * BLOCK >= size:
            raise InputError(f"rotation data at block {start} is outside the file", path=path,
                             field="ROTATION:DATA_START")


def check_c3d(path: str | Path) -> C3DLayout:
    """The file's layout, or an InputError naming what is inconsistent (see the module docstring).

    A file whose data section is shorter than its frame count promises is "truncated" and names
    both counts.
    """
    path = Path(path)
    with path.open("rb") as f:
        buf = f.read()
    size = len(buf)
    if size < BLOCK + 4 or buf[1] != 0x50:
        raise InputError("not a C3D file (no C3D header block)", path=path, field="header")
    pblock = buf[0]
    pstart = (pblock - 1) * BLOCK
    if pblock < 2 or pstart + 4 > size:
        raise InputError(f"parameter section at block {pblock} is outside the file", path=path,
                         field="header")
    processor = _PROCESSORS.get(buf[pstart + 3])
    if processor is None:
        raise InputError(f"unknown processor type {buf[pstart + 3]}; expected 84 (Intel), 85 (DEC) "
                         "or 86 (MIPS)", path=path, field="parameters")
    endian = ">" if processor == "mips" else "<"
    n_blocks = buf[pstart + 2]
    pend = min(pstart + max(n_blocks, 1) * BLOCK, size)
    params = _parameters(buf, pstart + 4, pend, endian, path)

    _check_parameter_shapes(params, endian, processor, size, path)
    points, analog, first, last = struct.unpack(endian + "4H", buf[2:10])
    scale = _float(buf[12:16], processor)
    (data_start,) = struct.unpack(endian + "H", buf[16:18])
    rate = _float(buf[20:24], processor)
    used = _int_param(params, "POINT:USED", endian, processor)
    if used is not None and used != points:
        raise InputError(f"header says {points} points but POINT:USED says {used}", path=path,
                         field="POINT:USED")
    start_param = _int_param(params, "POINT:DATA_START", endian, processor)
    if start_param is not None and start_param != data_start:
        raise InputError(f"header says data starts at block {data_start} but POINT:DATA_START says "
                         f"{start_param}", path=path, field="POINT:DATA_START")
    if data_start < pblock + 1 or (data_start - 1) * BLOCK < pstart + 4:
        raise InputError(f"data start block {data_start} is not after the parameter section",
                         path=path, field="POINT:DATA_START")
    if not (np.isfinite(scale) and scale != 0.0):
        raise InputError(f"POINT:SCALE must be a non-zero number, got {scale}", path=path,
                         field="POINT:SCALE")
    if not (np.isfinite(rate) and rate > 0):
        raise InputError(f"frame rate must be positive, got {rate}", path=path, field="POINT:RATE")
    frames = last - first + 1
    frames_param = _int_param(params, "POINT:FRAMES", endian, processor)
    if last == 0xFFFF and frames_param is not None and frames_param > 0:
        frames = frames_param  # the header's 16 bits overflow; the parameter holds the count
    if first < 1 or frames < 1 or frames > MAX_FRAMES:
        raise InputError(f"frames {first}..{last} in the header are not a valid range", path=path,
                         field="header")
    labels = 0
    if "POINT:LABELS" in params:
        ptype, dims, _ = params["POINT:LABELS"]
        labels = dims[1] if ptype == -1 and len(dims) == 2 else (1 if ptype == -1 and len(dims) == 1 else 0)
        labels += sum(params[k][1][1] for k in params if k.startswith("POINT:LABELS") and k != "POINT:LABELS"
                      and params[k][0] == -1 and len(params[k][1]) == 2)
    if points and labels < points:
        raise InputError(f"POINT:LABELS names {labels} of {points} points", path=path, field="POINT:LABELS")
    float_data = scale < 0
    word = 4 if float_data else 2
    frame_bytes = (4 * points + analog) * word
    offset = (data_start - 1) * BLOCK
    present = (size - offset) // frame_bytes if frame_bytes and size >= offset else (frames if not frame_bytes else 0)
    if present < frames:
        raise InputError(f"truncated C3D: the header promises {frames} frames but the file holds "
                         f"{present} ({size} bytes, {offset + frames * frame_bytes} needed)", path=path,
                         field="frames")
    return C3DLayout(processor, points, analog, frames, int(present), float_data, data_start, float(rate),
                     labels, params)
