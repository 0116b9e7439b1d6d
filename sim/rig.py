"""The face rig's model: loading and checking it against config/rig.toml, forward kinematics
of the 30 marker sites, pose sampling, and the default fitted retarget.

Units and axes: the MJCF is in metres with the skull body's axes x forward (out of the face),
y to the performer's left, z up (MuJoCo's z-up world). Everything leaving this module is in the
project's head frame (docs/ARCHITECTURE.md): millimetres, x to the performer's left, y up, z out
of the face. ``_head_sites`` is the one place that converts (``MM_PER_M`` and ``HEAD_FROM_MJ``);
``mj_from_head`` is its inverse for drawing markers.
Site names are ``site_<MARKER>`` for every name of ``nsa.markers.MARKER_NAMES``.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from nsa.markers import MARKER_NAMES
from nsa.errors import NewerFileError
from nsa.paths import cache_dir, own_copy
from nsa.retarget import Retarget
from robot.config import RigConfig, load_rig
from sim.errors import RigModelError, TargetError

log = logging.getLogger(__name__)

MM_PER_M = 1000.0
# Column order taking skull-body axes (forward, left, up) to head-frame axes (left, up, forward).
HEAD_FROM_MJ = [1, 2, 0]
MJ_FROM_HEAD = [2, 0, 1]
ASSET_DIR = Path(__file__).resolve().parent / "assets" / "face_rig"
SCENE_XML = ASSET_DIR / "scene.xml"
RIG_XML = ASSET_DIR / "face_rig.xml"
HEAD_BODY = "skull"
SITE_PREFIX = "site_"


def _pair(lo_hi: Any) -> str:
    """A range as a person reads it: (0, 0.45), not (np.float64(0.0), np.float64(0.45))."""
    lo, hi = (float(x) for x in lo_hi)
    return f"({lo:g}, {hi:g})"


def _as_config(rig: RigConfig | str | Path | None) -> RigConfig:
    return rig if isinstance(rig, RigConfig) else load_rig(rig)


class FaceRig:
    """A compiled rig model bound to its config: index maps, limits, FK and sampling."""

    def __init__(self, model: mujoco.MjModel, config: RigConfig, model_path: Path | None = None):
        self.model = model
        self.config = config
        self.model_path = model_path
        self.check_config()
        m = model
        self.servo_names: tuple[str, ...] = config.servo_names
        self.joint_ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, s.joint) for s in config.servos])
        self.qpos_adr = m.jnt_qposadr[self.joint_ids].copy()
        self.dof_adr = m.jnt_dofadr[self.joint_ids].copy()
        self.actuator_ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, s.name)
                                      for s in config.servos])
        self.site_ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, SITE_PREFIX + n)
                                  for n in MARKER_NAMES])
        self.head_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, HEAD_BODY)
        self.limits = np.array([[s.min, s.max] for s in config.servos])
        self.neutral = np.array([s.neutral for s in config.servos])
        self._data = mujoco.MjData(m)

    @classmethod
    def from_xml_path(cls, model_path: str | Path | None = None,
                      rig: RigConfig | str | Path | None = None) -> "FaceRig":
        """Compile ``model_path`` (default: the scene around face_rig.xml) and bind it to the rig file."""
        path = Path(model_path) if model_path is not None else SCENE_XML
        try:
            model = mujoco.MjModel.from_xml_path(str(path))
        except ValueError as e:  # mujoco reports both a missing file and a bad model as ValueError
            raise RigModelError(f"{path}: does not compile ({e})") from e
        return cls(model, _as_config(rig), path)

    def check_config(self) -> None:
        """Every servo of the rig file has its joint and an actuator named after it, with equal limits."""
        m, problems = self.model, []
        where = self.config.path or "rig config"
        for s in self.config.servos:
            jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, s.joint)
            aid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, s.name)
            if jid < 0:
                problems.append(f"servo {s.name!r}: no joint {s.joint!r} in the model")
                continue
            if aid < 0:
                problems.append(f"servo {s.name!r}: no actuator named {s.name!r}")
                continue
            if m.actuator_trnid[aid, 0] != jid:
                problems.append(f"servo {s.name!r}: actuator drives joint "
                                f"{m.joint(m.actuator_trnid[aid, 0]).name!r}, rig file says {s.joint!r}")
            if not m.jnt_limited[jid] or not np.allclose(m.jnt_range[jid], (s.min, s.max), atol=1e-9):
                problems.append(f"servo {s.name!r}: joint range {_pair(m.jnt_range[jid])} != rig file "
                                f"{_pair((s.min, s.max))}")
            if not m.actuator_ctrllimited[aid] or not np.allclose(m.actuator_ctrlrange[aid], (s.min, s.max),
                                                                   atol=1e-9):
                problems.append(f"servo {s.name!r}: actuator ctrlrange {_pair(m.actuator_ctrlrange[aid])} != "
                                f"rig file {_pair((s.min, s.max))}")
        known = set(self.config.servo_names)
        extra = [m.actuator(i).name for i in range(m.nu) if m.actuator(i).name not in known]
        if extra:
            problems.append(f"actuators not in the rig file: {', '.join(extra)}")
        missing = [n for n in MARKER_NAMES if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, SITE_PREFIX + n) < 0]
        if missing:
            problems.append(f"marker sites missing: {', '.join(SITE_PREFIX + n for n in missing)}")
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, HEAD_BODY) < 0:
            problems.append(f"no head body named {HEAD_BODY!r}")
        if problems:
            raise RigModelError(f"{self.model_path or 'model'} disagrees with {where}: " + "; ".join(problems))

    # --- kinematics ---------------------------------------------------------------------------
    def head_sites(self, data: mujoco.MjData) -> np.ndarray:
        """The 30 marker sites (30, 3) in mm of the head frame, from ``data`` after kinematics."""
        return _head_sites(data, self.site_ids, self.head_id)

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Marker sites (mm, head frame) for joint angles ``q`` (n,) or (N, n) in servo order; no dynamics."""
        q = np.asarray(q, dtype=np.float64)
        single = q.ndim == 1
        qs = q[None] if single else q
        if qs.shape[1] != len(self.servo_names):
            raise TargetError(f"fk: expected {len(self.servo_names)} joint angles (servo order of the rig "
                              f"file), got {qs.shape[1]}")
        d, out = self._data, np.empty((len(qs), len(MARKER_NAMES), 3))
        for i, qq in enumerate(qs):
            d.qpos[self.qpos_adr] = qq
            mujoco.mj_kinematics(self.model, d)
            out[i] = _head_sites(d, self.site_ids, self.head_id)
        return out[0] if single else out

    def neutral_sites(self) -> np.ndarray:
        return self.fk(self.neutral)

    def satisfies_constraints(self, q: np.ndarray) -> np.ndarray:
        """(N,) bool: every cross-joint constraint of the rig file holds."""
        q = np.atleast_2d(q)
        ok = np.ones(len(q), dtype=bool)
        idx = {n: i for i, n in enumerate(self.servo_names)}
        for c in self.config.constraints:
            ok &= sum(coef * q[:, idx[n]] for n, coef in c.terms.items()) >= c.min
        return ok

    def sample_poses(self, n: int, rng: np.random.Generator, *, near_neutral: float = 0.5,
                     move_neck: bool = False) -> np.ndarray:
        """``n`` poses (n, n_servos) inside the limits and constraints: a mix of uniform poses and
        poses near neutral (where a face spends most of its time). The neck stays at neutral
        unless ``move_neck``: it does not move head-frame markers."""
        lo, hi = self.limits[:, 0], self.limits[:, 1]
        neck = np.array([name.startswith("neck_") for name in self.servo_names])
        out = np.empty((0, len(lo)))
        while len(out) < n:
            m = 2 * (n - len(out)) + 8
            uni = rng.uniform(lo, hi, size=(m, len(lo)))
            near = np.clip(self.neutral + rng.normal(scale=0.25 * (hi - lo), size=(m, len(lo))), lo, hi)
            pick = rng.random(m) < near_neutral
            q = np.where(pick[:, None], near, uni)
            if not move_neck:
                q[:, neck] = self.neutral[neck]
            out = np.vstack([out, q[self.satisfies_constraints(q)]])
        return out[:n]


def _head_sites(data: mujoco.MjData, site_ids: np.ndarray, head_id: int) -> np.ndarray:
    rot = data.xmat[head_id].reshape(3, 3)
    local = (data.site_xpos[site_ids] - data.xpos[head_id]) @ rot
    return local[:, HEAD_FROM_MJ] * MM_PER_M


def mj_from_head(points_mm: np.ndarray, data: mujoco.MjData, head_id: int) -> np.ndarray:
    """Head-frame points (..., 3) mm -> world positions (..., 3) m for the pose in ``data``."""
    local = np.asarray(points_mm)[..., MJ_FROM_HEAD] / MM_PER_M
    return data.xpos[head_id] + local @ data.xmat[head_id].reshape(3, 3).T


def fit_retarget(rig: FaceRig, *, n_samples: int = 1500, seed: int = 0,
                 source_neutral: np.ndarray | None = None, source_frames: np.ndarray | None = None,
                 markers: tuple[str, ...] = MARKER_NAMES, **hyper: object) -> Retarget:
    """Fit a ``Retarget`` on ``n_samples`` sampled poses of ``rig`` (FK passed in as arrays).

    ``source_neutral`` defaults to the canonical head-frame face (``nsa.prep.headframe``);
    ``markers``: the source's markers (a reduced set fits on the rig's sites of those only).
    """
    from nsa.markers import indices
    from nsa.prep.headframe import CANONICAL_FACE

    if source_neutral is None:
        source_neutral = CANONICAL_FACE[indices(markers)]
    rng = np.random.default_rng(seed)
    q = rig.sample_poses(n_samples, rng)
    sites = rig.fk(q)
    return Retarget(seed=seed, **hyper).fit(  # type: ignore[arg-type]
        rig.servo_names, rig.limits, rig.neutral, rig.neutral_sites(), q, sites,
        source_neutral=source_neutral, source_frames=source_frames,
        fk=rig.fk if source_frames is not None else None, markers=markers)


def default_retarget_path(rig_path: RigConfig | str | Path | None = None, model_path: str | Path | None = None,
                          markers: tuple[str, ...] = MARKER_NAMES) -> Path:
    """Where ``default_retarget`` caches the fit for this rig file, model and marker set (fitted or
    not; nothing is compiled): the key hashes the rig file, the MJCF files and the retarget code."""
    import nsa.retarget as rt

    config = _as_config(rig_path)
    h = hashlib.sha256()
    for p in (config.path, RIG_XML, Path(model_path) if model_path is not None else SCENE_XML, Path(rt.__file__)):
        h.update(Path(p).read_bytes() if p is not None else b"")
    if tuple(markers) != MARKER_NAMES:  # the canonical 30 keep the key they had
        h.update(" ".join(markers).encode())
    return cache_dir() / f"retarget_{h.hexdigest()[:16]}.npz"


def default_retarget(rig_path: str | Path | None = None, *, source_neutral: np.ndarray | None = None,
                     model_path: str | Path | None = None, markers: tuple[str, ...] = MARKER_NAMES) -> Retarget:
    """The default fitted retarget for the rig, fitted once and cached in ``nsa.paths.cache_dir()``.

    The cache key hashes the rig file, the MJCF files and the retarget code, so editing any of
    them refits. ``source_neutral`` (M, 3) mm re-aims the warp at a performer's neutral face.
    ``markers``: a reduced set's canonical markers get their own fit (on the rig's sites of those
    markers, as ``nsa retarget fit`` would make it) and their own cache file.
    """
    rig = FaceRig.from_xml_path(model_path, rig_path)
    path = default_retarget_path(rig.config, rig.model_path, markers)
    ret = None
    if path.exists():
        try:
            ret = Retarget.load(path)
        except NewerFileError as e:  # a newer nsa's fit: kept, this nsa's own beside it (nsa.paths.own_copy)
            path = own_copy(path)
            log.info("cached retarget was made by a newer nsa (%s): kept; this nsa uses its own copy %s", e, path.name)
            ret = Retarget.load(path) if path.exists() else None
    if ret is None:
        log.info("fitting the default retarget%s (cached at %s)",
                 "" if tuple(markers) == MARKER_NAMES else f" on {len(markers)} markers", path)
        ret = fit_retarget(rig, markers=tuple(markers))
        ret.save(path)
    return ret if source_neutral is None else ret.with_source(source_neutral)
