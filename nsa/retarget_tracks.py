"""Tracks -> servo angles: what lets an ARKit-style capture (or a tracks model's synthesis) drive
the head. Two ways, one interface (``servos(values, channels) -> (T, n) rad``):

- **A mapping table** (``TracksMap``, config/arkit_map.toml, read by the strict loader
  ``nsa.config``): each servo's angle is its neutral plus a weighted sum of blendshape weights.
  Weights are clipped to 0..1 first (what ARKit reports; a synthesised or noisy track can stray),
  so the angle of servo j ranges over ``neutral_j + sum(negative gains) .. neutral_j + sum(positive
  gains)``; ``check_rig`` refuses a table whose range leaves a servo's limits, or that can break a
  cross-joint constraint, so the table alone never asks for an angle the head cannot take (the
  clip to the limits after it is a backstop, and the safety gate after that).
- **A fitted map** (``TracksRetarget``): an RBF (``scipy.interpolate.RBFInterpolator``, kernel
  and smoothing chosen on held-out frames, as the marker retarget chooses them on held-out
  poses) from the channels to the servo angles, fitted on paired frames -- a tracks capture and
  the servo angles of the same frames (``nsa retarget fit-tracks`` pairs a tracks data set with
  the marker data set of the same takes and retargets the markers with the marker retarget).

Input channels that the map neither uses nor lists as unused are an error naming them (never
silently dropped); mapped channels missing from the input are reported (they count as 0).
Channel names match ARKit's without case (Live Link Face writes ``EyeBlinkLeft``).
The module is pure: rig limits, neutrals and constraints come in as arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import RBFInterpolator

from nsa.arkit import ARKIT_NAMES, arkit_name, live_link_pose_name
from nsa.config import Field, ListOf, MapOf, Table, did_you_mean, load
from nsa.errors import InputError, ModelFileError
from nsa.io.arrayfile import load_arrays, read_kind, save_arrays
from nsa.paths import CONFIG_DIR

ARKIT_MAP = CONFIG_DIR / "arkit_map.toml"
FORMAT = "nsa-tracks-retarget"
FORMAT_VERSION = 1

MAP_SCHEMA = Table({
    "name": Field(str),
    "arkit": Field(bool, default=True, help="channel names are ARKit's 52 (checked, case-free)"),
    "servo": MapOf(MapOf(Field(float, min=-5.0, max=5.0)), required=True),
    "unused": ListOf(Field(str), default=[]),
})

# A constraint as the rig file gives it: (name, {servo: coefficient}, minimum).
Constraint = tuple[str, dict[str, float], float]


def _key(name: str, arkit: bool) -> str:
    return (arkit_name(name) or live_link_pose_name(name) or name) if arkit else name


@dataclass(frozen=True)
class TracksMap:
    """Servo -> {channel: gain (rad per unit weight)}; ``unused``: channels known to drive nothing."""

    name: str
    gains: dict[str, dict[str, float]]
    unused: tuple[str, ...] = ()
    arkit: bool = True
    path: Path | None = field(default=None, compare=False)

    @property
    def channels(self) -> tuple[str, ...]:
        """Every channel the table names (mapped or unused), in first-seen order."""
        out: list[str] = []
        for g in self.gains.values():
            out += [c for c in g if c not in out]
        return tuple(out + [c for c in self.unused if c not in out])

    def gain_range(self, servo: str) -> tuple[float, float]:
        """The most negative and most positive change of ``servo`` over weights in 0..1."""
        g = np.array(list(self.gains.get(servo, {}).values()) or [0.0])
        return float(g[g < 0].sum()), float(g[g > 0].sum())

    def check_rig(self, servo_names: Sequence[str], limits: np.ndarray, neutral: np.ndarray,
                  constraints: Sequence[Constraint] = ()) -> None:
        """An InputError (naming the map file and servo) when a servo is unknown, or when some
        weights in 0..1 would take a servo past its limits or break a constraint."""
        names = list(servo_names)
        lim, q0 = np.asarray(limits, dtype=np.float64), np.asarray(neutral, dtype=np.float64)
        for s in self.gains:
            if s not in names:
                raise InputError(f"unknown servo{did_you_mean(s, names)}; the rig's servos are "
                                 f"{', '.join(names)}", path=self.path, field=f"servo.{s}")
        for s in self.gains:
            j = names.index(s)
            lo, hi = self.gain_range(s)
            if q0[j] + lo < lim[j, 0] - 1e-9 or q0[j] + hi > lim[j, 1] + 1e-9:
                raise InputError(f"weights in 0..1 reach {q0[j] + lo:.3f}..{q0[j] + hi:.3f} rad, outside "
                                 f"the servo's limits {lim[j, 0]:g}..{lim[j, 1]:g} (neutral {q0[j]:g})",
                                 path=self.path, field=f"servo.{s}")
        chans = self.channels
        for cname, terms, minimum in constraints:
            # sum(coef * q) is linear in the weights: its least value takes each weight at 0 or 1.
            base = sum(c * q0[names.index(s)] for s, c in terms.items() if s in names)
            per_w = {ch: sum(c * self.gains.get(s, {}).get(ch, 0.0) for s, c in terms.items()) for ch in chans}
            least = base + sum(min(0.0, v) for v in per_w.values())
            if least < minimum - 1e-9:
                raise InputError(f"weights in 0..1 can bring constraint {cname} to {least:.3f} (< {minimum:g})",
                                 path=self.path, field="servo")

    def matrix(self, channels: Sequence[str], servo_names: Sequence[str]) -> np.ndarray:
        """``(C, n)`` gains for input ``channels`` (in order) onto ``servo_names``; an input channel
        the table does not name is an InputError listing every such channel."""
        own = {_key(c, self.arkit): c for c in self.channels}
        unknown = [c for c in channels if _key(c, self.arkit) not in own]
        if unknown:
            # tracks that are not blendshapes (EMA sensors) need a table or a fitted map of their own
            raise InputError(f"channel(s) {unknown} are not in the mapping; map them under [servo.*] or list "
                             f"them in unused{' (in a copy of this table)' if len(unknown) == len(channels) else ''}, "
                             "or give your own table (--tracks-map) or a fitted map (nsa retarget fit-tracks, "
                             "then --retarget)", path=self.path, field="unused")
        G = np.zeros((len(channels), len(servo_names)))
        for j, s in enumerate(servo_names):
            g = {_key(c, self.arkit): v for c, v in self.gains.get(s, {}).items()}
            for i, c in enumerate(channels):
                G[i, j] = g.get(_key(c, self.arkit), 0.0)
        return G

    def missing(self, channels: Sequence[str]) -> list[str]:
        """Channels the table maps onto a servo that the input does not have (they count as 0)."""
        have = {_key(c, self.arkit) for c in channels}
        mapped = [c for g in self.gains.values() for c in g]
        return sorted({c for c in mapped if _key(c, self.arkit) not in have})

    def servos(self, values: np.ndarray, channels: Sequence[str], servo_names: Sequence[str],
               limits: np.ndarray, neutral: np.ndarray) -> np.ndarray:
        """Tracks ``(T, C)`` -> servo angles ``(T, n)`` rad: weights clipped to 0..1, then
        ``neutral + w @ G``, clipped to the limits (a backstop: ``check_rig`` proves it is not needed)."""
        w = _values(values, channels)
        G = self.matrix(channels, servo_names)
        lim = np.asarray(limits, dtype=np.float64)
        q = np.asarray(neutral, dtype=np.float64)[None] + np.clip(w, 0.0, 1.0) @ G
        return np.clip(q, lim[:, 0], lim[:, 1])


def load_tracks_map(path: str | Path = ARKIT_MAP) -> TracksMap:
    """A mapping table (TOML): ``[servo.NAME] channel = gain``, ``unused = [...]``. With
    ``arkit = true`` (the default) every channel must be one of ARKit's 52 names."""
    path = Path(path)
    doc = load(path, MAP_SCHEMA)
    arkit = bool(doc["arkit"])
    if arkit:
        lower = [n.lower() for n in ARKIT_NAMES]
        named = [(f"servo.{s}.{c}", c) for s, g in doc["servo"].items() for c in g]
        for i, c in enumerate(doc["unused"]):
            if live_link_pose_name(c) is None:
                named.append((f"unused[{i}]", c))
        for where, c in named:
            if arkit_name(c) is None:
                hint = did_you_mean(c.lower(), lower)
                raise InputError(f"{c!r} is not an ARKit blendshape{hint}", path=path, field=where)
    return TracksMap(doc.get("name", path.stem), {s: dict(g) for s, g in doc["servo"].items()},
                     tuple(doc["unused"]), arkit, path)


def _values(values: np.ndarray, channels: Sequence[str]) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 3 and v.shape[2] == 1:
        v = v[:, :, 0]
    if v.ndim != 2 or v.shape[1] != len(channels):
        raise InputError(f"expected tracks (T, {len(channels)}), got {v.shape}", field="tracks")
    if not np.isfinite(v).all():
        raise InputError("tracks contain NaN or inf", field="tracks")
    return v


# --- the fitted map ------------------------------------------------------------------------------
class TracksRetarget:
    """RBF map from channel values to servo angles, fitted on paired frames.

    Hyper-parameters in ``__init__``; ``fit`` returns ``self``; fitted attributes end in ``_``.
    """

    def __init__(self, kernels: Sequence[str] = ("thin_plate_spline", "linear"),
                 smoothings: Sequence[float] = (0.0, 1e-3, 1e-1), neighbors: int | None = 64,
                 max_samples: int = 3000, val_fraction: float = 0.2, seed: int = 0):
        self.kernels = tuple(kernels)
        self.smoothings = tuple(float(s) for s in smoothings)
        self.neighbors = neighbors
        self.max_samples = max_samples
        self.val_fraction = val_fraction
        self.seed = seed

    def fit(self, channels: Sequence[str], servo_names: Sequence[str], limits: np.ndarray,
            neutral: np.ndarray, X: np.ndarray, Q: np.ndarray) -> TracksRetarget:
        """``X (N, C)`` channel values, ``Q (N, n)`` the servo angles of the same frames."""
        self.channels_, self.servo_names_ = tuple(channels), tuple(servo_names)
        X = _values(X, channels)
        Q = np.asarray(Q, dtype=np.float64)
        n = len(self.servo_names_)
        if Q.shape != (len(X), n) or not np.isfinite(Q).all():
            raise InputError(f"expected ({len(X)}, {n}) finite servo angles, got {Q.shape}", field="Q")
        if len(X) < 50:
            raise InputError(f"need at least 50 paired frames, got {len(X)}", field="X")
        self.limits_ = np.asarray(limits, dtype=np.float64).reshape(n, 2)
        self.neutral_q_ = np.asarray(neutral, dtype=np.float64).reshape(n)
        rng = np.random.default_rng(self.seed)
        # Consecutive frames are near copies: subsample evenly in random order, then hold out a
        # block of them, so validation measures frames the map was not fitted on.
        keep = rng.permutation(len(X))[: self.max_samples + int(self.max_samples * self.val_fraction)]
        n_val = max(1, int(len(keep) * self.val_fraction))
        val, tr = keep[:n_val], keep[n_val:]
        self.mu_, self.sd_ = X[tr].mean(0), np.maximum(X[tr].std(0), 1e-6)
        trials: list[dict[str, Any]] = []
        for kernel in self.kernels:
            for smoothing in self.smoothings:
                rbf = self._rbf(X[tr], Q[tr], kernel, smoothing)
                err = np.abs(np.clip(rbf((X[val] - self.mu_) / self.sd_), self.limits_[:, 0],
                                     self.limits_[:, 1]) - Q[val])
                trials.append({"kernel": kernel, "smoothing": smoothing,
                               "median_rad": float(np.median(err)), "p95_rad": float(np.percentile(err, 95)),
                               "rms_rad": float(np.sqrt((err ** 2).mean()))})
        best = min(trials, key=lambda t: float(t["rms_rad"]))
        self.kernel_, self.smoothing_ = str(best["kernel"]), float(best["smoothing"])
        self.validation_ = {k: best[k] for k in ("median_rad", "p95_rad", "rms_rad")}
        self.selection_ = trials
        self._x_train, self._y_train = (X[keep] - self.mu_) / self.sd_, Q[keep]
        self._map = self._rbf(X[keep], Q[keep], self.kernel_, self.smoothing_)
        return self

    def _rbf(self, X: np.ndarray, Q: np.ndarray, kernel: str, smoothing: float) -> RBFInterpolator:
        nb = None if self.neighbors is None or self.neighbors >= len(X) else self.neighbors
        return RBFInterpolator((X - self.mu_) / self.sd_, Q, kernel=kernel, smoothing=smoothing,
                               neighbors=nb)

    def _check_fitted(self) -> None:
        if not hasattr(self, "_map"):
            raise InputError("this TracksRetarget is not fitted; call fit() or load()", field="retarget")

    def servos(self, values: np.ndarray, channels: Sequence[str], servo_names: Sequence[str] | None = None,
               limits: np.ndarray | None = None, neutral: np.ndarray | None = None) -> np.ndarray:
        """Tracks ``(T, C)`` in ``channels`` -> servo angles ``(T, n)``, clipped to the limits.
        The channels must be the ones it was fitted on (any order); another set is an InputError."""
        self._check_fitted()
        own = {_key(c, True): i for i, c in enumerate(self.channels_)}
        got = [_key(c, True) for c in channels]
        if sorted(got) != sorted(own):
            missing = [c for c in self.channels_ if _key(c, True) not in got]
            extra = [c for c in channels if _key(c, True) not in own]
            raise InputError(f"the tracks retarget was fitted on other channels (missing {missing}, "
                             f"unknown {extra})", field="channels")
        if servo_names is not None and tuple(servo_names) != self.servo_names_:
            raise InputError(f"the tracks retarget drives {self.servo_names_}, the rig has {tuple(servo_names)}",
                             field="servos")
        v = _values(values, channels)[:, [got.index(k) for k in own]]
        q = self._map((v - self.mu_) / self.sd_) if len(v) else np.empty((0, len(self.servo_names_)))
        return np.clip(q, self.limits_[:, 0], self.limits_[:, 1])

    def summary(self) -> dict[str, Any]:
        self._check_fitted()
        return {"kind": "tracks", "channels": list(self.channels_), "servo_names": list(self.servo_names_),
                "kernel": self.kernel_, "smoothing": self.smoothing_, "n_samples": int(len(self._x_train)),
                "validation": self.validation_, "selection": self.selection_}

    _ARRAYS = ("limits_", "neutral_q_", "mu_", "sd_", "_x_train", "_y_train")

    def save(self, path: str | Path) -> Path:
        """One arrayfile of kind ``nsa-tracks-retarget`` (atomic)."""
        self._check_fitted()
        arrays = {k.strip("_"): np.asarray(getattr(self, k)) for k in self._ARRAYS}
        meta = {"hyper": {"kernels": list(self.kernels), "smoothings": list(self.smoothings),
                          "neighbors": self.neighbors, "max_samples": self.max_samples,
                          "val_fraction": self.val_fraction, "seed": self.seed}, **self.summary()}
        return save_arrays(path, FORMAT, FORMAT_VERSION, arrays, meta, compress=False)

    @classmethod
    def load(cls, path: str | Path) -> TracksRetarget:
        meta, arrays = load_arrays(path, FORMAT, FORMAT_VERSION, what="tracks retarget file",
                                   required=[k.strip("_") for k in cls._ARRAYS])
        try:
            self = cls(**meta["hyper"])
            self.channels_ = tuple(meta["channels"])
            self.servo_names_ = tuple(meta["servo_names"])
            self.kernel_, self.smoothing_ = str(meta["kernel"]), float(meta["smoothing"])
            self.validation_, self.selection_ = meta["validation"], meta["selection"]
        except (KeyError, TypeError, ValueError) as e:
            raise ModelFileError(f"missing or malformed metadata ({e})", path=path) from e
        for k in cls._ARRAYS:
            setattr(self, k, np.asarray(arrays[k.strip("_")], dtype=np.float64))
        c, n = len(self.channels_), len(self.servo_names_)
        if (self._x_train.shape[1:] != (c,) or self._y_train.shape != (len(self._x_train), n)
                or self.limits_.shape != (n, 2) or not all(np.isfinite(getattr(self, k)).all() for k in cls._ARRAYS)):
            raise ModelFileError(f"stored arrays do not fit {c} channels and {n} servos", path=path)
        nb = None if self.neighbors is None or self.neighbors >= len(self._x_train) else self.neighbors
        self._map = RBFInterpolator(self._x_train, self._y_train, kernel=self.kernel_,
                                    smoothing=self.smoothing_, neighbors=nb)
        return self


def is_tracks_retarget(path: str | Path) -> bool:
    """Whether ``path`` is a fitted tracks retarget file (not the marker retarget)."""
    try:
        return read_kind(path) == FORMAT
    except (InputError, OSError):
        return False


# --- driving the head from a tracks file ---------------------------------------------------------
def tracks_driver(retarget: str | Path | None = None, tracks_map: str | Path | None = None
                  ) -> TracksMap | TracksRetarget:
    """The map that turns tracks into servo angles: a fitted tracks retarget file, else a mapping
    table (default config/arkit_map.toml). A marker retarget file is a one-line error."""
    if retarget is not None and tracks_map is not None:
        raise InputError("give a tracks retarget or a mapping table, not both", field="--retarget")
    if retarget is not None:
        if not is_tracks_retarget(retarget):
            raise InputError("not a tracks retarget (a marker retarget maps markers, not tracks); fit one "
                             "with `nsa retarget fit-tracks` or use --tracks-map", path=retarget,
                             field="--retarget")
        return TracksRetarget.load(retarget)
    return load_tracks_map(tracks_map or ARKIT_MAP)


def servos_from_tracks(values: np.ndarray, channels: Sequence[str], driver: TracksMap | TracksRetarget,
                       servo_names: Sequence[str], limits: np.ndarray, neutral: np.ndarray,
                       constraints: Sequence[Constraint] = ()) -> tuple[np.ndarray, dict[str, Any]]:
    """``(q (T, n) rad, report)``: the tracks through ``driver`` onto the rig's servos (a mapping
    table is first checked against the rig's limits and constraints)."""
    report: dict[str, Any]
    if isinstance(driver, TracksMap):
        driver.check_rig(servo_names, limits, neutral, constraints)
        q = driver.servos(values, channels, servo_names, limits, neutral)
        report = {"driver": "map", "path": str(driver.path), "missing_channels": driver.missing(channels)}
    else:
        q = driver.servos(values, channels, servo_names, limits, neutral)
        report = {"driver": "fitted", "kernel": driver.kernel_, "validation": driver.validation_}
    return q, {**report, "channels": len(channels), "frames": int(len(q))}


class TracksServos:
    """A tracks model's output onto the rig, shaped as the live and replay paths' retargeter
    (``nsa.live.ports.Retargeter``): ``markers_to_servos`` takes the synthesised frames
    ``(C, 1)`` / ``(T, C, 1)`` (or ``(T, C)``) in ``channels`` and returns ``(n,)`` / ``(T, n)`` rad.
    A mapping table is checked against the rig's limits and constraints once, here."""

    def __init__(self, driver: TracksMap | TracksRetarget, channels: Sequence[str], servo_names: Sequence[str],
                 limits: np.ndarray, neutral: np.ndarray, constraints: Sequence[Constraint] = ()):
        self.driver = driver
        self.channels = tuple(channels)
        self._names = tuple(servo_names)
        self._limits = np.asarray(limits, dtype=np.float64)
        self._neutral = np.asarray(neutral, dtype=np.float64)
        # Both refuse channels they cannot place before anything moves, naming them.
        servos_from_tracks(np.zeros((1, len(self.channels))), self.channels, driver, self._names,
                           self._limits, self._neutral, constraints)

    @property
    def servo_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def neutral_q_(self) -> np.ndarray:
        return self._neutral

    @property
    def limits_(self) -> np.ndarray:
        return self._limits

    def markers_to_servos(self, markers: np.ndarray) -> np.ndarray:
        v = np.asarray(markers, dtype=np.float64)
        single = v.ndim == 1 or (v.ndim == 2 and v.shape == (len(self.channels), 1))
        q = self.driver.servos(v.reshape(1, -1) if single else v, self.channels, self._names,
                               self._limits, self._neutral)
        return q[0] if single else q


def paired_frames(tracks_data: Any, markers_data: Any, markers_to_servos: Any
                  ) -> tuple[np.ndarray, np.ndarray, tuple[str, ...], list[str]]:
    """Paired frames for ``TracksRetarget.fit`` from two ``nsa.dataset.Dataset``s of the same
    takes (matched by take id; e.g. ``nsa corpus make --motion tracks`` and the marker corpus of
    the same seed): ``(X (N, C), Q (N, n), channels, take ids)``. ``markers_to_servos(markers,
    names, align)`` maps one take's lab-frame markers (T, M, 3), their canonical names (all 30 or
    a reduced set's) and its alignment (``TakeData.align``) to servo angles (T, n)."""
    ids = {t.take_id for t in markers_data.takes}
    pairs = [t for t in tracks_data.takes if t.take_id in ids]
    if not pairs:
        raise InputError("no take id is in both data sets; pair a tracks data set with the marker data "
                         "set of the same takes", path=getattr(tracks_data, "folder", None))
    X, Q, used = [], [], []
    channels: tuple[str, ...] | None = None
    for rec in pairs:
        tk = tracks_data.load_take(rec)
        mk = markers_data.load_take(rec.take_id)
        if tk.kind != "tracks" or mk.kind != "markers":
            raise InputError(f"take {rec.take_id}: expected tracks in the first data set and markers "
                             f"in the second, got {tk.kind} and {mk.kind}", path=rec.motion)
        if channels is None:
            channels = tk.channels
        elif tk.channels != channels:
            raise InputError("tracks takes name different channels", path=rec.motion, field="channels")
        n = min(tk.n_frames, mk.n_frames)
        X.append(tk.tracks[:n])
        Q.append(np.asarray(markers_to_servos(mk.markers[:n], mk.marker_names, mk.align)))
        used.append(rec.take_id)
    assert channels is not None
    return np.concatenate(X), np.concatenate(Q), channels, used
