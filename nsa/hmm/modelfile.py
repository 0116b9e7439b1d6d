"""Model files: one ``.npz`` (numbers only, ``allow_pickle=False``) holding the AVHMM's arrays, the
preprocessor's arrays and a JSON metadata record (format version, hyper-parameters, the caller's
metadata, a hash of the training data, and a SHA-256 of every array).

Loading refuses, with a ModelFileError naming the file and what is wrong, a file that is not a
zip, is truncated, lacks or adds an array, has an array whose bytes no longer match its hash, or
has another format version; then the model's own ``validate()`` checks shapes and values.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from nsa.errors import InputError, ModelFileError
from nsa.hmm.avhmm import AVHMM
from nsa.io.atomic import atomic_path

FORMAT = "nsa-avhmm"
FORMAT_VERSION = 1
_META = "__meta__"


def array_sha256(a: np.ndarray) -> str:
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def data_sha256(model: AVHMM) -> str:
    """Hash of the training data the model saw (visual and audio frames, take lengths)."""
    h = hashlib.sha256()
    for a in (model.train_visual_, model.train_audio_, model.lengths_):
        h.update(array_sha256(np.asarray(a)).encode())
    return h.hexdigest()


def _digest(meta: dict[str, Any]) -> str:
    body = {k: v for k, v in meta.items() if k != "digest"}
    return hashlib.sha256(json.dumps(body, sort_keys=True).encode()).hexdigest()


def save_model(path: str | Path, model: AVHMM, preprocessor: Any = None,
               meta: dict[str, Any] | None = None) -> Path:
    """Write ``model`` (+ the preprocessor that made its visual parameters) to ``path`` atomically."""
    path = Path(path)
    arrays = {f"hmm.{k}": v for k, v in model.to_arrays().items()}
    if preprocessor is not None:
        arrays.update({f"prep.{k}": np.asarray(v) for k, v in preprocessor.to_arrays().items()})
    for k, v in arrays.items():
        if v.dtype == object:
            raise InputError("object arrays cannot be stored without pickle", field=k)
    record = {"format": FORMAT, "format_version": FORMAT_VERSION,
              "params": {k: (v.item() if isinstance(v, np.generic) else v)
                         for k, v in model.get_params().items()},
              "meta": meta or {}, "data_sha256": data_sha256(model),
              "arrays": {k: {"shape": list(v.shape), "dtype": v.dtype.str,
                             "sha256": array_sha256(v)} for k, v in arrays.items()}}
    record["digest"] = _digest(record)
    blob = np.frombuffer(json.dumps(record, sort_keys=True).encode(), dtype=np.uint8)
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays, **{_META: blob})
    return path


def read_model_file(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The metadata record and verified arrays of a model file (no objects built yet)."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError("no such model file", path=path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, zlib.error) as e:
        raise ModelFileError(f"not a readable model file (truncated or corrupt?): {e}",
                             path=path) from e
    if _META not in data:
        raise ModelFileError("no metadata record: not an nsa model file", path=path, field=_META)
    try:
        meta = json.loads(bytes(data.pop(_META)).decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ModelFileError(f"metadata is not valid JSON: {e}", path=path, field=_META) from e
    if meta.get("format") != FORMAT:
        raise ModelFileError(f"expected format {FORMAT!r}, got {meta.get('format')!r}",
                             path=path, field="format")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ModelFileError(f"expected format_version {FORMAT_VERSION}, got "
                             f"{meta.get('format_version')!r}; retrain with this nsa version",
                             path=path, field="format_version")
    if meta.get("digest") != _digest(meta):
        raise ModelFileError("metadata digest mismatch: the file was modified", path=path,
                             field="digest")
    listed = meta.get("arrays", {})
    if set(listed) != set(data):
        raise ModelFileError(f"arrays {sorted(set(listed) ^ set(data))} are missing or unexpected",
                             path=path, field="arrays")
    for k, v in data.items():
        if array_sha256(v) != listed[k]["sha256"]:
            raise ModelFileError("array contents do not match their recorded hash (tampered?)",
                                 path=path, field=k)
    return meta, data


def load_model(path: str | Path) -> tuple[AVHMM, Any, dict[str, Any]]:
    """``(model, preprocessor or None, metadata)`` from a file written by ``save_model``."""
    meta, data = read_model_file(path)
    hmm = {k[4:]: v for k, v in data.items() if k.startswith("hmm.")}
    prep = {k[5:]: v for k, v in data.items() if k.startswith("prep.")}
    try:
        model = AVHMM.from_arrays(meta["params"], hmm)
        model.validate()
    except InputError as e:
        raise ModelFileError(str(e), path=path) from e
    except (KeyError, TypeError) as e:
        raise ModelFileError(f"missing or malformed model field: {e}", path=path) from e
    if model.n_states != len(model.startprob_):
        raise ModelFileError(f"n_states {model.n_states} but {len(model.startprob_)} states stored",
                             path=path, field="n_states")
    preprocessor = None
    if prep:
        from nsa.prep.pipeline import Preprocessor

        try:
            preprocessor = Preprocessor.from_arrays(prep)
        except (KeyError, ValueError, TypeError) as e:
            raise ModelFileError(f"preprocessor arrays are malformed: {e}", path=path,
                                 field="prep") from e
    return model, preprocessor, meta["meta"]
