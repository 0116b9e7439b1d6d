"""The one file format for fitted artefacts (HMM models, banks, the classifier, the retarget).

One ``.npz`` (numbers only, read with ``allow_pickle=False``) holding the named arrays and a JSON
metadata record under ``__meta__``: the file's ``format`` (its kind, e.g. ``"nsa-avhmm"``) and
``format_version``, the caller's metadata keys beside them, the shape, dtype and SHA-256 of every
array, and a ``digest`` (SHA-256 of the rest of the record). Writes are atomic (``nsa.io.atomic``).

Reading refuses, with a ModelFileError naming the file and what was expected, a file that is
missing, not a zip, truncated, of another kind or version, whose record was edited, that lacks
or adds an array, or whose array bytes no longer match their hash.
"""

from __future__ import annotations

import hashlib
import json
import weakref
import zipfile
import zlib
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from nsa.errors import InputError, ModelFileError, NewerFileError
from nsa.io.atomic import atomic_path
from nsa.io.jsonable import json_default

META_KEY = "__meta__"
# What a damaged zip or .npy header makes zipfile/numpy raise (found by fuzzing: a flipped flag
# bit gives "encrypted" RuntimeErrors or NotImplementedError for a made-up compression method).
_UNREADABLE = (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zlib.error,
               NotImplementedError, RuntimeError, SyntaxError, TypeError, IndexError,
               UnicodeDecodeError, AttributeError)
_RESERVED = ("format", "format_version", "arrays", "digest")


def array_sha256(a: np.ndarray) -> str:
    """SHA-256 of an array's dtype, shape and bytes (so a reshaped or recast array differs)."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


_HELD_DIGESTS: dict[int, tuple[weakref.ref[np.ndarray], str]] = {}


def held_array_sha256(a: np.ndarray) -> str:
    """``array_sha256`` of an array that is replaced, never edited, once per array object: a
    fitted model's training frames (a fit, a load and ``nsa adapt``'s copies all assign new
    arrays; 6 MB for the default bank, most of what a per-call key would hash). Not for arrays
    edited in place: their digest would be the first one's."""
    if not isinstance(a, np.ndarray):
        return array_sha256(np.asarray(a))
    key = id(a)
    held = _HELD_DIGESTS.get(key)
    if held is None or held[0]() is not a:
        def forget(_: object) -> None:  # the entry leaves with its array, before its id is reused
            _HELD_DIGESTS.pop(key, None)

        held = (weakref.ref(a, forget), array_sha256(a))
        _HELD_DIGESTS[key] = held
    return held[1]


def _digest(record: Mapping[str, Any]) -> str:
    body = {k: v for k, v in record.items() if k != "digest"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def save_arrays(path: str | Path, kind: str, version: int, arrays: Mapping[str, np.ndarray],
                meta: Mapping[str, Any] | None = None, *, compress: bool = True) -> Path:
    """Write ``arrays`` and ``meta`` (JSON-able; numpy scalars are converted) as one ``kind`` file."""
    path = Path(path)
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    for k, v in arrays.items():
        if v.dtype == object:
            raise InputError("object arrays cannot be stored without pickle", field=k)
    if META_KEY in arrays:
        raise InputError(f"{META_KEY!r} is reserved for the metadata record", field=META_KEY)
    clash = sorted(set(meta or {}) & set(_RESERVED))
    if clash:
        raise InputError(f"metadata keys {clash} are reserved by the file format", field="meta")
    # Round-trip through JSON first, so the digest is computed on what a reader will see.
    record: dict[str, Any] = json.loads(json.dumps(dict(meta or {}), default=json_default))
    record.update({"format": kind, "format_version": version,
                   "arrays": {k: {"shape": list(v.shape), "dtype": v.dtype.str,
                                  "sha256": array_sha256(v)} for k, v in arrays.items()}})
    record["digest"] = _digest(record)
    blob = np.frombuffer(json.dumps(record, sort_keys=True).encode(), dtype=np.uint8)
    save = np.savez_compressed if compress else np.savez
    members: dict[str, Any] = {**arrays, META_KEY: blob}
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            save(fh, **members)
    return path


def read_kind(path: str | Path) -> str | None:
    """The ``format`` a file declares (None if it is not an arrayfile); arrays are not verified."""
    try:
        with np.load(Path(path), allow_pickle=False) as z:
            if META_KEY not in z.files:
                return None
            kind = json.loads(bytes(z[META_KEY]).decode()).get("format")
    except _UNREADABLE:
        return None
    return kind if isinstance(kind, str) else None


def load_arrays(path: str | Path, kind: str, versions: int | Collection[int],
                required: Collection[str] = (), what: str | None = None
                ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(record, arrays)`` of a ``kind`` file of one of ``versions``, every array verified.

    ``record`` holds the caller's metadata keys (plus ``format``, ``format_version``, ``arrays``,
    ``digest``); ``required`` array names must be present; ``what`` names the file in messages
    ("model file"; default: the kind).
    """
    path = Path(path)
    what = what or f"{kind} file"
    ok_versions = {versions} if isinstance(versions, int) else set(versions)
    if not path.is_file():
        raise ModelFileError(f"no such {what}", path=path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except _UNREADABLE as e:
        raise ModelFileError(f"not a readable {what} (truncated or corrupt?): {e}",
                             path=path) from e
    if META_KEY not in data:
        raise ModelFileError(f"no metadata record: not an nsa {what}", path=path,
                             field=META_KEY)
    try:
        record = json.loads(bytes(data.pop(META_KEY)).decode())
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError) as e:
        raise ModelFileError(f"metadata is not valid JSON: {e}", path=path, field=META_KEY) from e
    if not isinstance(record, dict):
        raise ModelFileError("metadata is not a JSON object", path=path, field=META_KEY)
    if record.get("format") != kind:
        raise ModelFileError(f"expected a {kind} file, got format {record.get('format')!r}",
                             path=path, field="format")
    version = record.get("format_version")
    want = " or ".join(str(v) for v in sorted(ok_versions))
    if isinstance(version, int) and not isinstance(version, bool) and version > max(ok_versions):
        # a later layout of this kind: a newer nsa wrote it (a user who downgraded, or a colleague's file)
        raise NewerFileError(f"made by a newer nsa ({kind} format_version {version}; this one reads {want}): "
                             "upgrade nsa, or rebuild it with this nsa version", path=path, field="format_version")
    if not isinstance(version, int) or version not in ok_versions:
        raise ModelFileError(f"expected {kind} format_version {want}, got "
                             f"{record.get('format_version')!r}; refit it with this nsa version",
                             path=path, field="format_version")
    if record.get("digest") != _digest(record):
        raise ModelFileError("metadata digest mismatch: the file was modified", path=path,
                             field="digest")
    listed = record.get("arrays")
    if not isinstance(listed, dict) or set(listed) != set(data):
        extra = sorted(set(listed or {}) ^ set(data)) if isinstance(listed, dict) else "all"
        raise ModelFileError(f"arrays {extra} are missing or unexpected", path=path, field="arrays")
    for k, v in data.items():
        if not isinstance(listed[k], dict) or array_sha256(v) != listed[k].get("sha256"):
            raise ModelFileError("array contents do not match their recorded hash (tampered?)",
                                 path=path, field=k)
    missing = sorted(set(required) - set(data))
    if missing:
        raise ModelFileError(f"missing arrays {missing}", path=path, field="arrays")
    return record, data
