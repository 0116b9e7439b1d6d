"""SimBackend: the MuJoCo face rig behind robot.backend.Backend (radians by servo name).

The MJCF position actuators are the servos' position loops (gain, force limit); what MJCF lacks
is the Dynamixel's motion profile, so each physics step moves the actuator's setpoint towards the
goal no faster than the rig file's ``max_speed`` and ``max_accel`` (the Profile Velocity /
Profile Acceleration registers of the real servo). Time: with ``realtime=False`` every
``write_targets`` advances the simulation by one motion frame (1 / rig frame rate) after
setting the goals, so a loop that sends one frame per call plays at sim speed; with
``realtime=True`` the simulation is first advanced to the wall clock, then the goals are set.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

import mujoco
import numpy as np

from robot.backend import ServoState
from robot.config import RigConfig
from robot.errors import UnknownServoError
from sim.errors import DivergenceError, RigModelError, TargetError
from sim.rig import FaceRig

# Stall torque / stall current of each servo model (datasheet values): read_state reports the
# current the actuator's torque would draw.
TORQUE_PER_AMP = {"XM430-W350": 4.1 / 2.3, "XL330-M288": 0.52 / 1.47, "XL430-W250": 1.4 / 1.3}
AMBIENT_C = 25.0
# Catch-up cap for realtime mode: a stalled caller must not make the simulation leap.
MAX_CATCHUP_S = 0.25


class SimBackend:
    """A Backend over the simulated rig. Use as a context manager: exit leaves the safe state."""

    def __init__(self, rig: RigConfig | str | Path | None = None, model_path: str | Path | None = None,
                 realtime: bool = False, *, clock: Callable[[], float] = time.monotonic):
        self.rig = FaceRig.from_xml_path(model_path, rig)
        self.config = self.rig.config
        self.model = self.rig.model
        self.realtime = realtime
        self._clock = clock
        self.frame_dt = 1.0 / self.config.frame_rate
        servos = self.config.servos
        unknown = sorted({s.model for s in servos} - set(TORQUE_PER_AMP))
        if unknown:
            raise RigModelError(f"{self.config.path}: no simulated servo model for {', '.join(unknown)}; "
                                f"known: {', '.join(TORQUE_PER_AMP)}")
        self._kt = np.array([TORQUE_PER_AMP[s.model] for s in servos])
        self._vmax = np.array([s.max_speed for s in servos])
        self._amax = np.array([s.max_accel for s in servos])
        self._index = {n: i for i, n in enumerate(self.rig.servo_names)}
        act = self.rig.actuator_ids
        self._kp = self.model.actuator_gainprm[act, 0].copy()
        self._bias = self.model.actuator_biasprm[act, :3].copy()
        self.data: mujoco.MjData | None = None
        self.goal = self.rig.neutral.copy()
        self.clamped = 0          # goals outside the joint limits, clamped as the servo's limit registers do
        self._torque = np.zeros(len(servos), dtype=bool)
        self._last_wall: float | None = None

    @property
    def servo_names(self) -> tuple[str, ...]:
        return self.rig.servo_names

    @property
    def time(self) -> float:
        """Simulated time in seconds since connect()."""
        return 0.0 if self.data is None else float(self.data.time)

    # --- Backend ------------------------------------------------------------------------------
    def connect(self) -> None:
        """A fresh simulation at the neutral pose, torque off (as a powered-up servo chain)."""
        d = mujoco.MjData(self.model)
        d.qpos[self.rig.qpos_adr] = self.rig.neutral
        d.ctrl[self.rig.actuator_ids] = self.rig.neutral
        mujoco.mj_forward(self.model, d)
        self.data = d
        self.goal = self.rig.neutral.copy()
        self._setpoint = self.rig.neutral.copy()
        self._setvel = np.zeros(len(self.goal))
        self._torque[:] = True
        self.disable_torque()
        self._last_wall = self._clock()

    def enable_torque(self, names: Iterable[str] | None = None) -> None:
        d = self._need_data()
        idx = self._indices(names)
        # A servo holds where it is when torque comes on, not where an old goal points.
        pos = d.qpos[self.rig.qpos_adr[idx]]
        self.goal[idx] = pos
        self._setpoint[idx] = pos
        self._setvel[idx] = 0.0
        d.ctrl[self.rig.actuator_ids[idx]] = pos
        self._set_torque(idx, True)

    def disable_torque(self, names: Iterable[str] | None = None) -> None:
        self._need_data()
        self._set_torque(self._indices(names), False)

    def write_targets(self, targets: Mapping[str, float]) -> None:
        self._need_data()
        if self.realtime:
            now = self._clock()
            if self._last_wall is not None:
                self.advance(min(now - self._last_wall, MAX_CATCHUP_S))
            self._last_wall = now
        for name, value in targets.items():
            i = self._index.get(name)
            if i is None:
                raise UnknownServoError(f"no servo named {name!r}; servos are {', '.join(self.servo_names)}")
            v = float(value)
            if not math.isfinite(v):
                raise TargetError(f"target for servo {name!r}: expected a finite angle in rad, got {value!r}")
            lo, hi = self.rig.limits[i]
            if not lo <= v <= hi:
                self.clamped += 1
                v = min(max(v, lo), hi)
            self.goal[i] = v
        if not self.realtime:
            self.advance(self.frame_dt)

    def read_state(self, names: Iterable[str] | None = None) -> dict[str, ServoState]:
        d = self._need_data()
        out = {}
        for i in self._indices(names):
            force = float(d.actuator_force[self.rig.actuator_ids[i]])
            out[self.servo_names[i]] = ServoState(
                position=float(d.qpos[self.rig.qpos_adr[i]]), velocity=float(d.qvel[self.rig.dof_adr[i]]),
                current=abs(force) / self._kt[i], temperature=AMBIENT_C, hardware_error=0)
        return out

    def close(self) -> None:
        """Leave the rig file's safe state: torque off, ease to neutral, or hold."""
        if self.data is None:
            return
        safe = self.config.safety.safe_state
        if safe == "torque_off":
            self.disable_torque()
        elif safe == "neutral":
            self.goal = self.rig.neutral.copy()
            self.advance(1.0)
        # "hold": goals stay where they are, torque stays on.

    def __enter__(self) -> "SimBackend":
        if self.data is None:
            self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- simulation ---------------------------------------------------------------------------
    def advance(self, seconds: float) -> None:
        """Step the physics for ``seconds``, moving each setpoint along the servo's motion profile."""
        d = self._need_data()
        m = self.model
        dt = m.opt.timestep
        act = self.rig.actuator_ids
        on = self._torque
        n = int(round(max(seconds, 0.0) / dt))
        for _ in range(n):
            err = self.goal - self._setpoint
            # Trapezoidal profile: accelerate at most amax, cruise at most vmax, and brake in time.
            v_stop = np.sqrt(2.0 * self._amax * np.abs(err)) * np.sign(err)
            v_want = np.clip(v_stop, -self._vmax, self._vmax)
            dv = np.clip(v_want - self._setvel, -self._amax * dt, self._amax * dt)
            self._setvel = self._setvel + dv
            step = self._setvel * dt
            overshoot = np.abs(step) >= np.abs(err)
            self._setpoint = np.where(overshoot, self.goal, self._setpoint + step)
            self._setvel = np.where(overshoot, 0.0, self._setvel)
            # A limp servo's setpoint follows the joint, so torque-on resumes without a jump.
            pos = d.qpos[self.rig.qpos_adr]
            self._setpoint = np.where(on, self._setpoint, pos)
            d.ctrl[act] = self._setpoint
            mujoco.mj_step(m, d)
        self.check_state()

    def check_state(self) -> None:
        """Raise DivergenceError on NaN/Inf state or any MuJoCo warning (dm_control's check)."""
        d = self._need_data()
        for name in ("qpos", "qvel", "qacc"):
            if not np.isfinite(getattr(d, name)).all():
                raise DivergenceError(f"simulation diverged at t={d.time:.3f}s: non-finite {name}")
        for i, w in enumerate(d.warning):
            if w.number:
                raise DivergenceError(f"MuJoCo warning {mujoco.mjtWarning(i).name} x{w.number} at t={d.time:.3f}s")

    def positions(self) -> np.ndarray:
        """Joint angles (n,) rad in servo order."""
        return self._need_data().qpos[self.rig.qpos_adr].copy()

    def sites(self) -> np.ndarray:
        """Achieved marker sites (30, 3) in mm of the head frame."""
        return self.rig.head_sites(self._need_data())

    def _set_torque(self, idx: np.ndarray, on: bool) -> None:
        act = self.rig.actuator_ids[idx]
        self.model.actuator_gainprm[act, 0] = self._kp[idx] if on else 0.0
        self.model.actuator_biasprm[act, :3] = self._bias[idx] if on else 0.0
        self._torque[idx] = on

    def _indices(self, names: Iterable[str] | None) -> np.ndarray:
        if names is None:
            return np.arange(len(self.servo_names))
        out = []
        for n in names:
            if n not in self._index:
                raise UnknownServoError(f"no servo named {n!r}; servos are {', '.join(self.servo_names)}")
            out.append(self._index[n])
        return np.array(out, dtype=int)

    def _need_data(self) -> mujoco.MjData:
        if self.data is None:
            raise RigModelError("SimBackend is not connected; call connect() or use it as a context manager")
        return self.data
