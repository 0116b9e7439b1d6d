"""Model files: one AVHMM (+ the preprocessor that made its visual parameters) as an
``nsa.io.arrayfile`` of kind ``nsa-avhmm``: the model's arrays under ``hmm.``, the preprocessor's
under ``prep.``, and in the record its hyper-parameters (``params``), the caller's ``meta`` and a
hash of the training data (``data_sha256``).

Beyond the arrayfile's checks (damaged, tampered, other kind or version), loading runs the
model's own ``validate()`` on shapes and values. ``model_arrays`` / ``build_model`` /
``build_preprocessor`` are the pieces a bank file reuses for each of its models.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from nsa.errors import InputError, ModelFileError
from nsa.hmm.avhmm import AVHMM
from nsa.io.arrayfile import array_sha256, load_arrays, save_arrays
from nsa.prep.pipeline import Preprocessor
from nsa.prep.tracks import TracksPreprocessor

FORMAT = "nsa-avhmm"
FORMAT_VERSION = 1


def data_sha256(model: AVHMM) -> str:
    """Hash of the training data the model saw (visual and audio frames, take lengths)."""
    h = hashlib.sha256()
    for a in (model.train_visual_, model.train_audio_, model.lengths_):
        h.update(array_sha256(np.asarray(a)).encode())
    return h.hexdigest()


def model_params(model: AVHMM) -> dict[str, Any]:
    """The model's hyper-parameters as plain JSON values."""
    return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in model.get_params().items()}


def model_arrays(model: AVHMM, preprocessor: Any = None) -> dict[str, np.ndarray]:
    """The arrays of a model file: ``hmm.<name>`` (+ ``prep.<name>``)."""
    arrays = {f"hmm.{k}": np.asarray(v) for k, v in model.to_arrays().items()}
    if preprocessor is not None:
        arrays.update({f"prep.{k}": np.asarray(v) for k, v in preprocessor.to_arrays().items()})
    return arrays


def sub_arrays(arrays: dict[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    """The arrays whose names start with ``prefix``, the prefix stripped."""
    return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}


def build_model(params: Any, hmm: dict[str, np.ndarray], path: Path) -> AVHMM:
    """An AVHMM from its stored hyper-parameters and arrays, validated (ModelFileError if not)."""
    try:
        model = AVHMM.from_arrays(params, hmm)
        model.validate()
    except InputError as e:
        raise ModelFileError(str(e), path=path) from e
    except (KeyError, TypeError, AttributeError) as e:
        raise ModelFileError(f"missing or malformed model field: {e}", path=path) from e
    if model.n_states != len(model.startprob_):
        raise ModelFileError(f"n_states {model.n_states} but {len(model.startprob_)} states stored",
                             path=path, field="n_states")
    return model


def build_preprocessor(prep: dict[str, np.ndarray], path: Path) -> Preprocessor | TracksPreprocessor | None:
    """The stored preprocessor (None when the file holds none): a tracks one when it says so."""
    if not prep:
        return None
    try:
        if "prep_kind" in prep:
            return TracksPreprocessor.from_arrays(prep)
        return Preprocessor.from_arrays(prep)
    except (KeyError, ValueError, TypeError) as e:
        raise ModelFileError(f"preprocessor arrays are malformed: {e}", path=path,
                             field="prep") from e


def save_model(path: str | Path, model: AVHMM, preprocessor: Any = None,
               meta: dict[str, Any] | None = None) -> Path:
    """Write ``model`` (+ the preprocessor that made its visual parameters) to ``path`` atomically."""
    arrays = model_arrays(model, preprocessor)
    record = {"params": model_params(model), "meta": meta or {}, "data_sha256": data_sha256(model)}
    return save_arrays(path, FORMAT, FORMAT_VERSION, arrays, record)


def read_model_file(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The metadata record and verified arrays of a model file (no objects built yet)."""
    return load_arrays(path, FORMAT, FORMAT_VERSION, what="model file")


def load_model(path: str | Path) -> tuple[AVHMM, Preprocessor | None, dict[str, Any]]:
    """``(model, preprocessor or None, metadata)`` from a file written by ``save_model``."""
    path = Path(path)
    record, data = read_model_file(path)
    model = build_model(record.get("params"), sub_arrays(data, "hmm."), path)
    meta = record.get("meta")
    if not isinstance(meta, dict):
        raise ModelFileError("missing or malformed metadata", path=path, field="meta")
    return model, build_preprocessor(sub_arrays(data, "prep."), path), meta
