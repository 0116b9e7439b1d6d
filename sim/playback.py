"""Play a servo trajectory or marker motion on the simulated rig, through the hardware's gate.

Every frame goes through ``robot.safety.SafetyGate`` (joint limits, cross-joint constraints,
velocity and acceleration caps, watchdog) exactly as on the Dynamixel bus, with the gate's clock
on simulated time. Motion at another frame rate is resampled (``nsa.prep.markers.resample_frames``)
to the rig's frame rate, the rate the gate's caps are defined at.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nsa.prep.markers import load_markers, resample_frames
from nsa.io.servocsv import is_servo_csv, read_servo_csv
from nsa.live.drive import play_frames
from nsa.markers import MARKER_GROUPS, MARKER_NAMES, N_MARKERS, indices
from nsa.retarget import Retarget
from robot.config import RigConfig
from robot.safety import SafetyGate
from sim.backend import SimBackend
from sim.errors import SimError, TargetError

# Tolerances for counting violations of the achieved motion: the position loop may overshoot a
# little past a goal at the limit, and a finite-difference speed is noisy by a step or two.
LIMIT_TOL_RAD = 0.01
SPEED_TOL = 0.10
FACE_GROUPS = ("mouth", "brows", "lids", "cheeks", "jaw")
# Measured on corpus takes (docs/results/sim_chain.md): commanding two frames early halves the
# jaw's tracking error in laughs; three is as good, four overshoots.
LEAD_FRAMES = 2


@dataclass
class PlaybackReport:
    """What a playback did. Arrays are per rig frame; ``to_json()`` is the summary."""
    servo_names: tuple[str, ...]
    fps: float
    target_q: np.ndarray          # (T, n) what was asked (rad)
    sent_q: np.ndarray            # (T, n) what the gate sent
    achieved_q: np.ndarray        # (T, n) joint angles after each frame
    target_sites: np.ndarray      # (T, 30, 3) FK of target_q clipped to the limits, mm head frame
    achieved_sites: np.ndarray    # (T, 30, 3) mm head frame
    qpos: np.ndarray              # (T, nq) full state for rendering
    wall_time_s: float
    limits: np.ndarray            # (n, 2)
    max_speed: np.ndarray         # (n,)
    gate_stats: dict[str, Any]
    input_sites: np.ndarray | None = None   # (T, M, 3) rig-space input markers, when markers were played
    extra: dict[str, Any] = field(default_factory=dict)
    input_markers: tuple[str, ...] = MARKER_NAMES  # the M canonical names of input_sites (a reduced set's own)

    @property
    def n_frames(self) -> int:
        return len(self.target_q)

    @property
    def sim_time_s(self) -> float:
        return self.n_frames / self.fps

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second (> 1: faster than real time)."""
        return self.sim_time_s / max(self.wall_time_s, 1e-9)

    def tracking_mm(self) -> dict[str, Any]:
        """Achieved vs target-pose marker sites (rig space, mm): servo dynamics and the gate's caps."""
        return _site_errors(self.achieved_sites, self.target_sites)

    def marker_error_mm(self) -> dict[str, Any] | None:
        """Achieved vs input markers (rig space, mm): the whole chain, retarget included."""
        if self.input_sites is None:
            return None
        return _site_errors(self.achieved_sites[:, indices(self.input_markers)], self.input_sites, self.input_markers)

    def limit_violations(self) -> dict[str, int]:
        lo, hi = self.limits[:, 0] - LIMIT_TOL_RAD, self.limits[:, 1] + LIMIT_TOL_RAD
        bad = (self.achieved_q < lo) | (self.achieved_q > hi)
        return {n: int(c) for n, c in zip(self.servo_names, bad.sum(axis=0)) if c}

    def speed_violations(self) -> dict[str, int]:
        v = np.abs(np.diff(self.achieved_q, axis=0)) * self.fps
        bad = v > self.max_speed * (1 + SPEED_TOL)
        return {n: int(c) for n, c in zip(self.servo_names, bad.sum(axis=0)) if c}

    def to_json(self) -> dict[str, Any]:
        return {"frames": self.n_frames, "fps": self.fps, "sim_time_s": self.sim_time_s,
                "wall_time_s": self.wall_time_s, "real_time_factor": self.real_time_factor,
                "tracking_mm": self.tracking_mm(), "marker_error_mm": self.marker_error_mm(),
                "limit_violations": self.limit_violations(), "speed_violations": self.speed_violations(),
                "gate": self.gate_stats, **self.extra,
                **({} if self.input_sites is None else {"input_markers": list(self.input_markers)})}


def _site_errors(a: np.ndarray, b: np.ndarray, names: tuple[str, ...] = MARKER_NAMES) -> dict[str, Any]:
    """RMS, p95 and max distance of sites ``a`` from ``b`` (T, M, 3) over the markers ``names``, and
    the RMS of each face group that has markers among them (a reduced set may have no lids)."""
    e = np.linalg.norm(a - b, axis=2)  # (T, M)
    cols = {g: [names.index(n) for n in MARKER_GROUPS[g] if n in names] for g in FACE_GROUPS}
    groups = {g: float(np.sqrt((e[:, c] ** 2).mean())) for g, c in cols.items() if c}
    return {"rms": float(np.sqrt((e ** 2).mean())), "p95": float(np.percentile(e, 95)), "max": float(e.max()),
            "rms_by_group": groups}


def gate_on_sim_time(backend: SimBackend) -> SafetyGate:
    """The safety gate over a simulated rig that runs on its simulated time: the gate's clock is
    the physics time and its waits advance the physics (one frame per ``write_targets``)."""
    return SafetyGate(backend, backend.config, clock=lambda: backend.time, sleep=backend.advance)


def play(motion: np.ndarray, fps: float, *, rig: RigConfig | str | Path | None = None,
         retarget: Retarget | None = None, source_neutral: np.ndarray | None = None,
         model_path: str | Path | None = None, settle_s: float = 0.0,
         lead_frames: int = LEAD_FRAMES, refine_steps: int = 0, plan: bool = True,
         markers: tuple[str, ...] = MARKER_NAMES) -> PlaybackReport:
    """Play ``motion`` on a fresh simulated rig and report what happened.

    ``motion``: servo angles (T, n) rad in the rig file's servo order, or markers (T, M, 3) mm
    in the performer's aligned head frame, the canonical ``markers`` (default all 30; a reduced
    set needs a ``retarget`` fitted on the same markers), retargeted with ``retarget`` (default:
    the cached ``sim.rig.default_retarget``), its warp re-aimed at ``source_neutral`` (M, 3) if given.
    ``settle_s`` holds the last frame a little longer. ``lead_frames``: each frame is commanded
    that many frames early, so that the servos (position loop plus the gate's caps, about two
    frames of lag) arrive on time; offline only, since it needs the future (0 behaves as live).
    Errors are measured against the motion at its own times either way. ``refine_steps`` > 0
    polishes each frame's RBF answer with that many bounded least-squares steps through the rig's
    FK (``Retarget.refine``): offline only, at 5-25 ms a frame; it pays on wide-open yawns
    (docs/results/sim_chain.md). ``plan``: the servo targets are first planned within the servos'
    speed and acceleration caps from the rest pose, as ``nsa replay`` plans a clip
    (``nsa.motion.plan.plan_offline``), so a capture's fast blink is not cut by the gate's rate
    clips; errors are still measured against the unplanned targets. False: the raw targets go
    to the gate (what a capture asks of the head, clips and all).
    """
    backend = SimBackend(rig, model_path=model_path)
    names = backend.servo_names
    m = np.asarray(motion, dtype=np.float64)
    input_sites = None
    extra: dict[str, Any] = {"input": "servos"}
    if m.ndim == 3 and m.shape[1:] == (len(markers), 3):
        if retarget is None:
            from sim.rig import default_retarget
            retarget = default_retarget(backend.config.path, model_path=model_path, markers=tuple(markers))
        retarget.check_markers(markers, "the motion")  # before a warp on the wrong markers
        if source_neutral is not None:
            retarget = retarget.with_source(source_neutral)
        if tuple(retarget.servo_names) != names:
            raise SimError(f"the retarget drives servos {retarget.servo_names}, the rig has {names}")
        m = resample_frames(m, fps, backend.config.frame_rate)
        input_sites = retarget.warp(m)
        t0 = time.perf_counter()
        m = (retarget.refine(input_sites, backend.rig.fk, steps=refine_steps, space="rig") if refine_steps > 0
             else retarget.markers_to_servos(input_sites, space="rig"))
        extra = {"input": "markers", "refine_steps": refine_steps,
                 "retarget_ms_per_frame": (time.perf_counter() - t0) * 1e3 / max(len(m), 1)}
    elif m.ndim == 2 and m.shape[1] == len(names):
        m = resample_frames(m, fps, backend.config.frame_rate)
    else:
        raise TargetError(f"motion: expected (T, {len(names)}) servo angles or (T, {len(markers)}, 3) markers, "
                          f"got {m.shape}")
    if len(m) == 0:
        raise TargetError("motion: no frames")
    if not np.isfinite(m).all():
        raise TargetError("motion: non-finite servo angles")
    n_hold = int(round(settle_s * backend.config.frame_rate))
    if n_hold:
        m = np.vstack([m, np.repeat(m[-1:], n_hold, axis=0)])
        if input_sites is not None:
            input_sites = np.concatenate([input_sites, np.repeat(input_sites[-1:], n_hold, axis=0)])
    n_frames = len(m)
    if lead_frames < 0:
        raise TargetError(f"lead_frames: expected >= 0, got {lead_frames}")
    lead = min(lead_frames, n_frames - 1)
    command = np.vstack([m[lead:], np.repeat(m[-1:], lead, axis=0)])
    if plan:  # what is commanded is planned, the lead included, so its first frame leaves the rest pose
        from nsa.motion.plan import Caps, plan_offline

        servos = backend.config.servos
        command = plan_offline(command, Caps.from_servos(servos), 1.0 / backend.config.frame_rate,
                               start=np.array([s.neutral for s in servos]))
    extra["lead_frames"] = lead
    extra["planned"] = plan
    achieved = np.empty_like(m)
    sites = np.empty((n_frames, N_MARKERS, 3))
    qpos = np.empty((n_frames, backend.model.nq))

    def observe(t: int) -> None:  # after frame t was sent (the gate is entered: the rig has data)
        assert backend.data is not None
        achieved[t] = backend.positions()
        sites[t] = backend.sites()
        qpos[t] = backend.data.qpos

    gate = gate_on_sim_time(backend)
    t0 = time.perf_counter()
    played = play_frames(gate, command, after_frame=observe)
    wall = time.perf_counter() - t0
    if played.stop_reason == "interrupted":
        raise KeyboardInterrupt  # the gate has left the safe state; the caller stops
    if played.stop_reason is not None:  # a latched fault: report the frames that were played
        extra["stop_reason"] = played.stop_reason
        n = played.frames
        m, achieved, sites, qpos = m[:n], achieved[:n], sites[:n], qpos[:n]
        input_sites = None if input_sites is None else input_sites[:n]
    sent = played.sent
    lo, hi = backend.rig.limits[:, 0], backend.rig.limits[:, 1]
    return PlaybackReport(
        servo_names=names, fps=backend.config.frame_rate, target_q=m, sent_q=sent, achieved_q=achieved,
        target_sites=backend.rig.fk(np.clip(m, lo, hi)), achieved_sites=sites, qpos=qpos, wall_time_s=wall,
        limits=backend.rig.limits, max_speed=np.array([s.max_speed for s in backend.config.servos]),
        gate_stats=gate.stats.as_dict() | {"backend_clamped": backend.clamped},
        input_sites=input_sites, extra=extra, input_markers=tuple(markers))


def load_motion(path: str | Path, rig: RigConfig, *, units: str | None = None,
                mapping: str | Path | None = None) -> tuple[np.ndarray, float, str, tuple[str, ...]]:
    """A file for ``nsa sim play``: ``(motion, fps, kind, markers)`` (``markers``: the canonical
    names of a marker file's M markers, all 30 or a reduced set; ``()`` for servos).

    A CSV whose header names servos is a servo trajectory (kind ``"servos"``, rad;
    ``nsa.io.servocsv``: a servo without a column holds its neutral). Anything else
    is a marker file read through ``nsa.prep.markers.load_markers`` and rigidly aligned on the skull
    markers to the canonical head frame (kind ``"markers"``, mm; a capture mapping's
    ``align = "none"``: already in head space, left as it is); alignment keeps the performer's
    own size, which the retarget's warp maps onto the rig. ``units`` and ``mapping`` are a
    manifest's columns of the same names (mm/cm/m; a config/mappings name or a .toml path), for a
    marker file in the user's own layout; a servo trajectory takes neither.
    """
    from nsa.errors import InputError

    path = Path(path)
    if is_servo_csv(path, rig.servo_names):
        if units is not None or mapping is not None:
            raise InputError("a servo trajectory (radians, servo columns) takes no marker units or mapping",
                             path=path, field="--mapping" if mapping is not None else "--units")
        q, fps = read_servo_csv(path, rig.servo_names, [s.neutral for s in rig.servos])
        return q, fps, "servos", ()
    aligned, fps, names = load_marker_file(path, rig, units=units, mapping=mapping)
    return aligned, fps, "markers", names


def load_marker_file(path: str | Path, rig: RigConfig, *, units: str | None = None,
                     mapping: str | Path | None = None) -> tuple[np.ndarray, float, tuple[str, ...]]:
    """A marker file read through ``nsa.prep.markers.load_markers`` at the rig's frame rate and
    rigidly aligned on the skull markers it has to the canonical head frame: ``(frames (T, M, 3)
    mm, fps, the M canonical names)``; a reduced set needs three skull markers not on one line,
    unless its mapping says ``align = "none"`` (already in head space: returned as it is)."""
    motion = load_markers(path, fps=rig.frame_rate, units=units, mapping=mapping)
    return to_head_frame(motion.points, motion.names, motion.align, path=path, mapping=mapping), motion.fps, \
        motion.names


def to_head_frame(points: np.ndarray, names: tuple[str, ...], align: str = "skull", *,
                  path: str | Path | None = None, mapping: str | Path | None = None) -> np.ndarray:
    """A capture's markers (T, M, 3) of canonical ``names`` in the canonical head frame: each frame
    fitted rigidly on the skull markers it has (the performer keeps their size), or, for takes
    already in head space (``align = "none"``), as they are. Too few skull markers is an
    InputError naming ``path`` (the file) and ``mapping`` (what it was read with) when given."""
    if align == "none":
        return points
    from nsa.prep.align import align_to_reference
    from nsa.prep.headframe import CANONICAL_FACE
    from nsa.prep.pipeline import skull_markers

    skull = skull_markers(names, path=path, mapping=mapping)
    rigid = [names.index(n) for n in skull]
    return align_to_reference(points, CANONICAL_FACE[indices(skull)], rigid, scale="none")[0]
