"""The one strict reader of every TOML and JSON configuration file the project reads.

A file is checked against a declarative schema: a ``Table`` of named ``Field``s (type, range,
choices, default), nested ``Table``s, ``ListOf`` (arrays, e.g. ``[[servo]]``) and ``MapOf``
(tables whose keys are data, e.g. ``fault_policy``). Every problem is an ``InputError`` naming
the file and the dotted key: an unknown key also names the closest valid one
(``rig.toml: safety.watchdog_msec: unknown key; did you mean 'watchdog_ms'?``), so a typo is
never a silent default. The result is plain dicts and lists, defaults filled in.

A key that is absent takes the field's ``default``; a field without a default is left out (so a
class's own default applies) unless ``required=True``. TOML has no null: a ``nullable`` field
accepts JSON's ``null`` and is otherwise simply left out.

A file made for a newer nsa (a user's config copied from a newer install, a downgrade) meets a key
this nsa does not know. The file can tell: a top-level ``nsa_version = "0.30.0"`` (accepted in
every document from nsa 0.29 on, and left out of the result) above this nsa's version makes every
unknown key "made by a newer nsa (...): upgrade nsa, or remove <key>". Without it only the key can
tell: one close to a valid key is a typo ("did you mean"), any other says it is not a key of this
nsa and that a newer nsa's file needs an upgrade (or the key removed). A format number above the
one this nsa writes (``Field(newer_above=N)``, the calibration file's ``format``) is a newer nsa's.
"""

from __future__ import annotations

import difflib
import json
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

from nsa import __version__
from nsa.errors import InputError
from nsa.paths import CONFIG_DIR

_MISSING: Any = object()


@dataclass(frozen=True)
class Field:
    """One scalar value: ``type`` (bool, int, float or str; a float field takes an int), an
    inclusive ``min``/``max`` (``gt``: exclusive lower bound), ``choices``, a ``default``."""

    type: type
    default: Any = _MISSING
    min: float | None = None
    max: float | None = None
    gt: float | None = None
    choices: tuple[Any, ...] | None = None
    nullable: bool = False
    required: bool = False
    help: str = ""
    # a format number: an integer above this one was written by a newer nsa (not a damaged file)
    newer_above: int | None = None


@dataclass(frozen=True)
class Table:
    """A table of known keys; any other key is an error. An absent table is read as empty."""

    fields: Mapping[str, Spec]
    required: bool = False
    help: str = ""


@dataclass(frozen=True)
class ListOf:
    """An array whose items all follow ``item``, with optional length bounds."""

    item: Spec
    min_len: int = 0
    max_len: int | None = None
    default: Any = _MISSING
    required: bool = False


@dataclass(frozen=True)
class MapOf:
    """A table whose keys are data (servo names, fault kinds); ``keys`` restricts them."""

    value: Spec
    keys: tuple[str, ...] | None = None
    default: Any = field(default_factory=dict)
    required: bool = False


Spec = Union[Field, Table, ListOf, MapOf]


def dataclass_table(cls: type, checks: Mapping[str, Spec] | None = None) -> Table:
    """A ``Table`` of a dataclass's fields, so a config section and the class that takes it
    cannot drift apart: each field's type from its annotation (``X | None`` is nullable),
    ``checks`` adding ranges or choices by name. Absent keys stay absent (the class's defaults)."""
    import dataclasses
    import typing

    hints = typing.get_type_hints(cls)
    out: dict[str, Spec] = {}
    for f in dataclasses.fields(cls):
        if checks and f.name in checks:
            out[f.name] = checks[f.name]
            continue
        t, args = hints[f.name], typing.get_args(hints[f.name])
        nullable = type(None) in args
        base = next((a for a in args if a is not type(None)), t) if args else t
        if base not in _TYPE_NAMES:
            raise TypeError(f"{cls.__name__}.{f.name}: declare it in checks ({t!r} has no default spec)")
        out[f.name] = Field(base, nullable=nullable)
    unknown = sorted(set(checks or {}) - set(out))
    if unknown:
        raise TypeError(f"checks for fields {cls.__name__} does not have: {unknown}")
    return Table(out)


class UnknownKeyError(InputError):
    """A key the schema does not have: a typo (``close``: the valid key nearest ``name``) or a key
    of a newer nsa's file (``writer``: the newer nsa_version the file declares). ``key`` is the
    dotted path."""

    def __init__(self, name: str, key: str, options: Any, *, path: Path | None = None, writer: str | None = None):
        self.key, self.close, self.writer = key, _closest(name, options), writer
        expected = f"expected some of {', '.join(sorted(str(o) for o in options))}"
        if writer is not None:  # the file says a newer nsa made it: the key is that nsa's
            msg = f"made by a newer nsa (nsa_version {writer}; this is nsa {__version__}): upgrade nsa, or remove {key}"
        elif self.close is not None:
            msg = f"unknown key; did you mean {self.close!r}? ({expected})"
        else:
            msg = (f"unknown key ({expected}): not a key of nsa {__version__}; a file for a newer nsa? "
                   f"upgrade nsa, or remove {key}")
        super().__init__(msg, path=path, field=key)


_VERSION = re.compile(r"(\d+)\.(\d+)\.(\d+)")


def version_tuple(version: str) -> tuple[int, int, int] | None:
    """``"0.29.0"`` -> (0, 29, 0); None when ``version`` is not three dot-separated numbers."""
    m = _VERSION.fullmatch(version)
    return None if m is None else (int(m.group(1)), int(m.group(2)), int(m.group(3)))


def _closest(name: str, options: Any) -> str | None:
    close = difflib.get_close_matches(name, sorted(str(o) for o in options), n=1, cutoff=0.6)
    return close[0] if close else None


def did_you_mean(name: str, options: Any) -> str:
    """``"; did you mean 'x'?"`` for the closest of ``options`` to ``name`` (empty if none)."""
    close = _closest(name, options)
    return f"; did you mean {close!r}?" if close else ""


def _join(where: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{where}[{key}]"
    return f"{where}.{key}" if where else key


_TYPE_NAMES = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _scalar(value: Any, spec: Field, where: str, path: Path | None) -> Any:
    def bad(msg: str) -> InputError:
        return InputError(msg, path=path, field=where or None)

    if value is None:
        if spec.nullable:
            return None
        raise bad(f"expected {_TYPE_NAMES.get(spec.type, spec.type.__name__)}, got null")
    t = spec.type
    ok = isinstance(value, t) and not (t is not bool and isinstance(value, bool))
    if t is float and isinstance(value, int) and not isinstance(value, bool):
        value, ok = float(value), True
    if not ok:
        raise bad(f"expected {_TYPE_NAMES.get(t, t.__name__)}, got {value!r}")
    if t is float and not math.isfinite(value):
        raise bad(f"expected a finite number, got {value!r}")
    if spec.newer_above is not None and t is int and value > spec.newer_above:
        raise bad(f"made by a newer nsa (format {value}; this nsa reads up to {spec.newer_above}): upgrade nsa, "
                  f"or make the file again with this one")
    if spec.choices is not None and value not in spec.choices:
        opts = ", ".join(repr(c) for c in spec.choices)
        hint = did_you_mean(value, [str(c) for c in spec.choices]) if isinstance(value, str) else ""
        raise bad(f"expected one of {opts}, got {value!r}{hint}")
    if spec.min is not None and value < spec.min:
        raise bad(f"expected >= {spec.min}, got {value!r}")
    if spec.gt is not None and value <= spec.gt:
        raise bad(f"expected > {spec.gt}, got {value!r}")
    if spec.max is not None and value > spec.max:
        raise bad(f"expected <= {spec.max}, got {value!r}")
    return value


def _table(value: Any, spec: Table, where: str, path: Path | None, writer: str | None) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise InputError(f"expected a table, got {value!r}", path=path, field=where or None)
    for key in value:
        if key not in spec.fields:
            raise UnknownKeyError(str(key), _join(where, str(key)), spec.fields, path=path, writer=writer)
    out: dict[str, Any] = {}
    for key, sub in spec.fields.items():
        here = _join(where, key)
        if key in value:
            out[key] = _check(value[key], sub, here, path, writer)
        elif isinstance(sub, Table):
            if sub.required:
                raise InputError("missing table", path=path, field=here)
            out[key] = _check({}, sub, here, path, writer)
        elif sub.required:
            raise InputError("missing key", path=path, field=here)
        elif sub.default is not _MISSING:
            out[key] = sub.default
    return out


# The top-level key by which a file says which nsa it was written for (this module's docstring).
VERSION_KEY = "nsa_version"


def _writer(value: Any, spec: Spec, path: Path | None) -> tuple[Any, str | None]:
    """``value`` without its ``nsa_version`` (when the schema has no key of that name), and that
    version when it is newer than this nsa (else None)."""
    if not isinstance(value, Mapping) or VERSION_KEY not in value or not isinstance(spec, (Table, MapOf)):
        return value, None
    if isinstance(spec, Table) and VERSION_KEY in spec.fields:
        return value, None
    declared = value[VERSION_KEY]
    got = version_tuple(declared) if isinstance(declared, str) else None
    if got is None:
        raise InputError(f"expected a version like {__version__!r}, got {declared!r}", path=path, field=VERSION_KEY)
    rest = {k: v for k, v in value.items() if k != VERSION_KEY}
    return rest, declared if got > (version_tuple(__version__) or (0, 0, 0)) else None


def check(value: Any, spec: Spec, *, where: str = "", path: str | Path | None = None) -> Any:
    """``value`` (parsed TOML/JSON) checked against ``spec``, defaults filled; else InputError.
    A whole document (``where`` empty) may say which nsa it was written for (``nsa_version``)."""
    p = None if path is None else Path(path)
    writer = None
    if not where:
        value, writer = _writer(value, spec, p)
    return _check(value, spec, where, p, writer)


def _check(value: Any, spec: Spec, where: str, p: Path | None, writer: str | None) -> Any:
    if isinstance(spec, Field):
        return _scalar(value, spec, where, p)
    if isinstance(spec, Table):
        return _table(value, spec, where, p, writer)
    if isinstance(spec, ListOf):
        if not isinstance(value, list):
            raise InputError(f"expected an array, got {value!r}", path=p, field=where or None)
        if len(value) < spec.min_len or (spec.max_len is not None and len(value) > spec.max_len):
            n = (f"{spec.min_len}" if spec.max_len == spec.min_len else
                 f"at least {spec.min_len}" if spec.max_len is None else
                 f"{spec.min_len} to {spec.max_len}")
            raise InputError(f"expected {n} items, got {len(value)}", path=p, field=where or None)
        return [_check(v, spec.item, _join(where, i), p, writer) for i, v in enumerate(value)]
    if isinstance(spec, MapOf):
        if not isinstance(value, Mapping):
            raise InputError(f"expected a table, got {value!r}", path=p, field=where or None)
        out = {}
        for key, v in value.items():
            if spec.keys is not None and key not in spec.keys:
                raise UnknownKeyError(str(key), _join(where, str(key)), spec.keys, path=p, writer=writer)
            out[key] = _check(v, spec.value, _join(where, key), p, writer)
        return out
    raise TypeError(f"not a config spec: {spec!r}")


def read_document(path: str | Path) -> dict[str, Any]:
    """A ``.toml`` or ``.json`` file parsed (not yet checked); a missing or unparsable file is an
    InputError naming it."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError("file not found", path=path) from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read: {e}", path=path) from e
    if path.suffix == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as e:
            raise InputError(f"not valid JSON: {e}", path=path) from e
        if not isinstance(doc, dict):
            raise InputError(f"expected a JSON object at the top, got {type(doc).__name__}",
                             path=path)
        return doc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"not valid TOML: {e}", path=path) from e


def load(path: str | Path, schema: Table) -> dict[str, Any]:
    """Read ``path`` (TOML, or JSON by its ``.json`` suffix) and check it against ``schema``."""
    return check(read_document(path), schema, path=path)


# -- config/model.toml ----------------------------------------------------------------------------
MODEL_CONFIG = CONFIG_DIR / "model.toml"
# The synthesis methods a user can name (``nsa synth --method``, config/live.toml ``method``):
# the paper's, and ``[synth.plus]`` below; ``nsa.hmm.synth.options_for`` maps them to options.
SYNTH_METHODS = ("avhmm", "avhmm+")

_SYNTH_FIELDS: dict[str, Spec] = {
    "weight": Field(float, min=0.0, help="visual transition cost weight"),
    "beam": Field(int, min=0, help="candidates kept per frame; 0: exact search"),
    "context": Field(int, min=0, help="± audio frames compared"),
    "metric": Field(str, choices=("state", "zscore")),
    "scope": Field(str, choices=("state", "all")),
    "soft": Field(float, min=0.0, help="min-marginal temperature; 0: Viterbi path"),
    "smooth": Field(int, min=0, help="Gaussian smoothing radius in frames"),
    "detail": Field(bool, help="render the chosen training frames' own markers, not their PCA reconstruction"),
    "gv": Field(bool, help="scale each marker group's motion to the training takes' global variance (offline)"),
    "gv_scale": Field(float, min=0.0, help="GV target as a fraction of the training takes' mean GV"),
    "head": Field(bool, help="output markers moved by the synthesised head motion (drives the neck)"),
    "context_dims": Field(int, min=0, help="audio cost in this many leading principal directions of "
                                           "the neighbourhoods (metric zscore); 0: all of them"),
    "context_whiten": Field(bool, help="scale those directions to unit spread"),
}

_FEATURE_CHECKS: dict[str, Spec] = {
    "numcep": Field(int, min=1), "nfilt": Field(int, min=1),
    "win_s": Field(float, gt=0.0, nullable=True), "nfft": Field(int, min=1, nullable=True),
    "lowfreq": Field(float, min=0.0), "highfreq": Field(float, gt=0.0, nullable=True),
    "preemph": Field(float, min=0.0, max=1.0), "ceplifter": Field(int, min=0),
    "window": Field(str, choices=("hamming", "rect")), "floor": Field(float, gt=0.0),
}


def model_schema() -> Table:
    """The schema of config/model.toml. ``[features]`` is ``nsa.features.MfccConfig``'s fields
    (ranges above for the ones it has); the other keys without a default stay absent, so the
    classes (Preprocessor, AVHMM, SynthOptions) keep the one copy of each default."""
    from nsa.features import MfccConfig  # numpy/scipy: only when a model config is read

    names = {f for f in MfccConfig.__dataclass_fields__}
    features = dataclass_table(MfccConfig, {k: v for k, v in _FEATURE_CHECKS.items() if k in names})
    return Table({
        "features": features,
        "pca": Table({
            "variance": Field(float, gt=0.0, max=1.0),
            "scale": Field(str, choices=("take", "frame", "none")),
            "identity_tol": Field(float, min=0.0),
            "reference": Field(str, nullable=True),
            "max_components": Field(int, min=1, nullable=True),
        }),
        "hmm": Table({
            "n_states": Field(int, min=1), "n_iter": Field(int, min=1), "tol": Field(float, min=0.0),
            "min_covar": Field(float, gt=0.0), "audio_min_covar": Field(float, gt=0.0),
            "n_restarts": Field(int, min=1), "random_state": Field(int, min=0),
        }),
        "synth": Table({**_SYNTH_FIELDS, "plus": Table(_SYNTH_FIELDS, required=True)}),
        "bank": Table({"plus_top_n": Field(int, min=1, default=1,
                                           help="T3: avhmm+ averages this many best models")}),
    })


def load_model_config(path: str | Path = MODEL_CONFIG) -> dict[str, Any]:
    """config/model.toml checked against ``model_schema()`` (every section present, maybe empty).
    ``[features]`` combinations the feature kernel would refuse at the first frame (``numcep`` above
    ``nfilt``, a band upside down) are refused here, naming the file."""
    from nsa.features import MfccConfig, check_layout

    doc = load(path, model_schema())
    try:
        check_layout(MfccConfig.from_mapping(doc["features"]))
    except InputError as e:
        raise InputError(str(e).removeprefix(f"{e.field}: "), path=path, field=e.field) from e
    return doc
