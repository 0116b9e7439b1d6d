"""Safety: pure functions that bound every command sent to the servos, and the gate that applies
them in front of any backend.

The functions work on arrays in servo order (scalars broadcast; int and float caps alike) and
return ``(safe, clipped)`` so they can be tested directly. The order inside the gate matters and
is what makes the guarantees hold: the goal is clipped to the joint limits and projected onto the
cross-joint constraints; the step from the last command is then bounded by the acceleration cap,
the velocity cap and the speed from which the joint can still stop inside its limits; a second
constraint projection inside the velocity box repairs what per-joint rate limiting can break.
Joint limits and velocity caps always hold; the acceleration cap holds unless a constraint
overrides it (counted as a constraint clip).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from robot.backend import Backend, BoundedReads, KeepsAlive, ServoState, WatchdogStops, fault_kinds
from robot.config import RigConfig
from robot.errors import CommError, RobotError, SafetyError, UnknownServoError

log = logging.getLogger(__name__)

ArrayLike = float | int | Sequence[float] | np.ndarray

CLIP_KINDS = ("limit", "velocity", "acceleration", "constraint", "nonfinite")
# Bus Watchdog recoveries listed in the stats (all are counted): a loaded pty saw 6-14 in one
# replay, and a show of hours on a flaky cable must not grow the JSON without end.
BUS_WATCHDOG_STOPS_KEPT = 100
_TOL = 1e-12


def _arr(x: ArrayLike, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if np.isnan(a).any():
        raise ValueError(f"{name} contains NaN: {a}")
    return a


# --- pure functions -------------------------------------------------------------------------
def clip_limits(goal: ArrayLike, lo: ArrayLike, hi: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Clip goals to [lo, hi]; returns (safe, clipped mask)."""
    g, lo_a, hi_a = _arr(goal, "goal"), _arr(lo, "lo"), _arr(hi, "hi")
    if np.any(lo_a > hi_a):
        raise ValueError(f"joint limits need lo <= hi, got lo={lo_a} hi={hi_a}")
    safe = np.clip(g, lo_a, hi_a)
    return safe, safe != g


def stopping_speed(distance: ArrayLike, max_accel: ArrayLike, dt: float) -> np.ndarray:
    """The largest speed from which braking by ``max_accel*dt`` per frame stops within
    ``distance`` (exact for the discrete frames, not the continuous sqrt(2ad))."""
    d = np.maximum(_arr(distance, "distance"), 0.0)
    a = _arr(max_accel, "max_accel")
    step = a * dt * dt
    # Braking from n*a*dt covers step*n(n+1)/2: find the whole frames n that fit, then the
    # speed whose n+1 frames (linear in v for that n) cover exactly d.
    with np.errstate(invalid="ignore", over="ignore"):
        n = np.floor((-1.0 + np.sqrt(1.0 + 8.0 * d / step)) / 2.0)
        n = np.where(np.isfinite(n), n, 0.0)
        v = (d + step * n * (n + 1) / 2.0) / (dt * (n + 1))
    return np.where(np.isinf(d), np.inf, v)


@dataclass(frozen=True)
class RateCaps:
    """Per-servo caps for :func:`limit_rate`. ``lo``/``hi`` are the joint limits the servo must
    always be able to stop inside of (infinite: no braking constraint)."""
    max_speed: ArrayLike
    max_accel: ArrayLike
    lo: ArrayLike = -math.inf
    hi: ArrayLike = math.inf

    @classmethod
    def from_rig(cls, rig: RigConfig) -> "RateCaps":
        s = rig.servos
        return cls(max_speed=np.array([x.max_speed for x in s]), max_accel=np.array([x.max_accel for x in s]),
                   lo=np.array([x.min for x in s]), hi=np.array([x.max for x in s]))


class RateClipped(NamedTuple):
    velocity: np.ndarray      # the velocity cap bound
    acceleration: np.ndarray  # the acceleration cap (or braking before a limit) bound

    def any(self) -> np.ndarray:
        return self.velocity | self.acceleration


def limit_rate(goal: ArrayLike, present: ArrayLike, prev_velocity: ArrayLike, dt: float,
               caps: RateCaps) -> tuple[np.ndarray, RateClipped]:
    """Bound the step from ``present`` toward ``goal`` by the velocity and acceleration caps.

    The speed toward the goal is the one from which the joint can still stop on it, so a
    reached goal is not overshot; the velocity window also keeps the joint able to stop inside
    ``caps.lo..hi``. Returns (safe positions, which cap bound per servo)."""
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt}")
    g, p, pv = _arr(goal, "goal"), _arr(present, "present"), _arr(prev_velocity, "prev_velocity")
    vmax, amax = _arr(caps.max_speed, "max_speed"), _arr(caps.max_accel, "max_accel")
    lo, hi = _arr(caps.lo, "lo"), _arr(caps.hi, "hi")
    if np.any(vmax <= 0) or np.any(amax <= 0):
        raise ValueError(f"caps must be > 0, got max_speed={vmax} max_accel={amax}")
    g, p, pv, vmax, amax, lo, hi = np.broadcast_arrays(g, p, pv, vmax, amax, lo, hi)
    d = g - p
    v_des = np.sign(d) * stopping_speed(np.abs(d), amax, dt)
    v_lo_vel = np.maximum(-vmax, -stopping_speed(p - lo, amax, dt))
    v_hi_vel = np.minimum(vmax, stopping_speed(hi - p, amax, dt))
    a_lo, a_hi = pv - amax * dt, pv + amax * dt
    # The velocity window (speed cap, able to stop inside the limits) wins over the acceleration
    # window; they are disjoint only from a state the caps did not produce (a measured start-up
    # velocity, a pose outside the limits) or by rounding, and then the nearest velocity is taken.
    v = np.clip(np.clip(v_des, a_lo, a_hi), v_lo_vel, np.maximum(v_hi_vel, v_lo_vel))
    empty = (np.maximum(v_lo_vel, a_lo) > np.minimum(v_hi_vel, a_hi) + 1e-9)
    bound = v != v_des
    vel = bound & (np.abs(v) >= vmax * (1 - 1e-12))
    safe = np.clip(p + v * dt, lo, hi)
    return safe, RateClipped(velocity=vel, acceleration=(bound & ~vel) | empty)


def constraint_matrix(rig: RigConfig) -> tuple[np.ndarray, np.ndarray]:
    """RigConfig.constraints as (A, b) over the rig's servo order: the feasible set is A q >= b."""
    names = rig.servo_names
    a = np.zeros((len(rig.constraints), len(names)))
    for k, c in enumerate(rig.constraints):
        for n, coef in c.terms.items():
            a[k, names.index(n)] = coef
    return a, np.array([c.min for c in rig.constraints], dtype=float)


def _project_one(y: np.ndarray, a: np.ndarray, b: float, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Exact Euclidean projection of y (in the box) onto {a.x >= b} within [lo, hi]:
    x = clip(y + lam*a, lo, hi) for the smallest lam >= 0 that satisfies the constraint."""
    if a @ y >= b:
        return y
    with np.errstate(divide="ignore", invalid="ignore"):
        brk = np.where(a > 0, (hi - y) / a, np.where(a < 0, (lo - y) / a, np.inf))
    finite = np.unique(brk[np.isfinite(brk) & (brk > 0)])
    f = lambda lam: a @ np.clip(y + lam * a, lo, hi)  # noqa: E731 - nondecreasing in lam
    prev_lam, prev_f = 0.0, a @ y
    for lam in finite:
        f_lam = f(lam)
        if f_lam >= b:  # the crossing is inside this linear piece
            return np.clip(y + (prev_lam + (b - prev_f) / (f_lam - prev_f) * (lam - prev_lam)) * a, lo, hi)
        prev_lam, prev_f = lam, f_lam
    free = ~(brk <= prev_lam)
    slope = float(a[free] @ a[free])
    if slope <= 0:  # infeasible inside the box: the closest the box allows
        return np.clip(y + prev_lam * a, lo, hi)
    return np.clip(y + (prev_lam + (b - prev_f) / slope) * a, lo, hi)


def project_constraints(q: ArrayLike, a: np.ndarray, b: np.ndarray, lo: ArrayLike = -math.inf,
                        hi: ArrayLike = math.inf, rounds: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """Move q onto {A q >= b} inside [lo, hi] (alternating exact projections, one per
    constraint); returns (safe, clipped mask). Infeasible inside the box: the closest point."""
    x = _arr(q, "q").copy()
    lo_a, hi_a = np.broadcast_to(_arr(lo, "lo"), x.shape), np.broadcast_to(_arr(hi, "hi"), x.shape)
    x0 = np.clip(x, lo_a, hi_a)
    x = x0.copy()
    a = np.atleast_2d(np.asarray(a, dtype=float))
    b = np.atleast_1d(np.asarray(b, dtype=float))
    if a.size:
        for _ in range(rounds):
            for k in range(a.shape[0]):
                x = _project_one(x, a[k], b[k], lo_a, hi_a)
            if np.all(a @ x >= b - 1e-12):
                break
    q_arr = _arr(q, "q")
    return x, np.abs(x - q_arr) > _TOL


# --- the gate -------------------------------------------------------------------------------
@dataclass(frozen=True)
class FaultEvent:
    time: float
    kind: str            # a fault-policy key: comm, overheating, overload, input_voltage, ...
    servo: str | None    # None: the whole bus
    action: str          # hold | neutral | torque_off
    message: str


@dataclass
class SafetyStats:
    """What the gate did. ``clips[servo][kind]`` counts frames in which that servo was clipped
    for that reason (kinds: limit, velocity, acceleration, constraint, nonfinite: a non-finite
    target, held at the last finite goal). ``nonfinite_commands`` counts frames refused because
    the command the gate computed was not finite (a ``nonfinite`` fault)."""
    servo_names: tuple[str, ...]
    frames: int = 0
    clips: dict[str, dict[str, int]] = field(default_factory=dict)
    watchdog_trips: int = 0
    faults: list[FaultEvent] = field(default_factory=list)
    nonfinite_commands: int = 0   # frames refused because the gate's own command was not finite
    # the backend's Bus Watchdog recoveries (its own list, WatchdogStops.watchdog_recoveries): the
    # servos that stopped themselves, and how the host found them; a log warning alone until
    # session 29, so a JSON reader saw a face that froze for a while and no reason
    bus_watchdog: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        for n in self.servo_names:
            self.clips.setdefault(n, {k: 0 for k in CLIP_KINDS})

    def count(self, kind: str, mask: np.ndarray) -> None:
        for i in np.flatnonzero(mask):
            self.clips[self.servo_names[i]][kind] += 1

    def by_kind(self) -> dict[str, int]:
        return {k: sum(c[k] for c in self.clips.values()) for k in CLIP_KINDS}

    def as_dict(self) -> dict:
        return {"frames": self.frames, "clips_by_kind": self.by_kind(),
                "clips": {n: {k: v for k, v in c.items() if v} for n, c in self.clips.items() if any(c.values())},
                "watchdog_trips": self.watchdog_trips,
                "faults": [f.__dict__ for f in self.faults],
                "nonfinite_commands": self.nonfinite_commands,
                "bus_watchdog_recoveries": len(self.bus_watchdog),
                "bus_watchdog_stops": [{"at_s": r["at_s"], "servos": list(r["servos"]), "cause": r["found"],
                                        "host_silent_ms": r["silent_ms"], "goal_writes": r["goal_writes"]}
                                       for r in self.bus_watchdog[:BUS_WATCHDOG_STOPS_KEPT]]}


class SafetyGate:
    """A Backend-like wrapper that bounds every command and keeps the head safe.

    ``send(targets)`` takes radians by servo name (a partial dict holds the others at their
    last goal) and returns what was actually written (all servos), or ``{}`` when a latched
    fault sends nothing. Faults (an exception from the backend, hardware-error bits, a
    temperature above ``safety.max_temperature_c``) are handled at once with the action that
    ``safety.fault_policy`` names for their kind, for the whole head, and latched until
    :meth:`clear_fault`; they are logged, kept in ``stats.faults`` and in ``fault``, and not
    raised, so a running loop stays in control. ``tick()`` runs the watchdog. As a context
    manager the gate connects and enables torque on entry and leaves ``safety.safe_state`` on
    any exit, Ctrl-C included; an exception that is not a servo fault propagates after that.
    """

    def __init__(self, backend: Backend, rig: RigConfig, clock: Callable[[], float] = time.monotonic, *,
                 sleep: Callable[[float], None] = time.sleep, check_every: int = 1):
        missing = sorted(set(rig.servo_names) - set(backend.servo_names))
        if missing:
            raise SafetyError(f"backend {type(backend).__name__} has no servo(s) {', '.join(missing)} "
                              f"of {rig.path or 'the rig'}")
        self.backend = backend
        self.rig = rig
        self.clock = clock
        self.sleep = sleep
        self.check_every = max(1, int(check_every))
        self.names = rig.servo_names
        self._ids = {s.name: s.id for s in rig.servos}
        self.caps = RateCaps.from_rig(rig)
        self.lo, self.hi = np.asarray(self.caps.lo), np.asarray(self.caps.hi)
        self.vmax = np.asarray(self.caps.max_speed)
        self.neutral = np.array([s.neutral for s in rig.servos])
        self._a, self._b = constraint_matrix(rig)
        self.dt = 1.0 / rig.frame_rate
        self.stats = SafetyStats(self.names)
        if isinstance(backend, WatchdogStops):
            self.stats.bus_watchdog = backend.watchdog_recoveries   # (the same list: kept up to date)
        self.mode = "idle"          # idle | running | watchdog | fault | closed
        self.fault: FaultEvent | None = None
        self.degraded: set[str] = set()  # servos lost that safety.continue_without lets the show go on without
        self.torque_on = False
        self._torque_off_failure: str | None = None  # the last torque-off error logged
        self._goal = self.neutral.copy()
        self._last: np.ndarray | None = None
        self._vel = np.zeros(len(self.names))
        self._t_send: float | None = None
        self._t_target: float | None = None

    # -- Backend-like surface --
    @property
    def servo_names(self) -> tuple[str, ...]:
        return self.names

    def connect(self) -> None:
        self.start()

    def enable_torque(self, names: Iterable[str] | None = None) -> None:
        self.backend.enable_torque(names)
        self.torque_on = True

    def disable_torque(self, names: Iterable[str] | None = None) -> None:
        self.backend.disable_torque(names)
        if names is None:
            self.torque_on = False

    def write_targets(self, targets: Mapping[str, float]) -> None:
        self.send(targets)

    def read_state(self, names: Iterable[str] | None = None) -> dict[str, ServoState]:
        return self.backend.read_state(names)

    def close(self) -> None:
        self.stop()

    def set_read_deadline(self, t: float | None) -> None:
        """When the next send is due (this gate's clock): the backend's state reads after each
        write end by then, where it can bound them (``BoundedReads``)."""
        if isinstance(self.backend, BoundedReads):
            self.backend.set_read_deadline(t)

    @property
    def cycle_marks(self) -> list[float] | None:
        """The backend's timing of the last write and its reads (``BoundedReads.marks``)."""
        return self.backend.marks if isinstance(self.backend, BoundedReads) else None

    @property
    def cycle_mark_names(self) -> tuple[str, ...]:
        return tuple(self.backend.mark_names) if isinstance(self.backend, BoundedReads) else ()

    def __enter__(self) -> "SafetyGate":
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- life cycle --
    def start(self) -> None:
        """Connect, seed the rate limiter from the measured pose, enable torque."""
        if self.mode == "closed":
            raise SafetyError("the safety gate was closed; make a new one")
        if self.mode != "idle":
            return
        self.backend.connect()
        self._seed_from_state()
        if self.fault is None:
            self.mode = "running"
            try:
                self.enable_torque()
            except CommError:
                # a servo that does not answer its torque-on: the start failed (a backend that can
                # switches every servo off first and says so; stop() applies the safe state too)
                raise
            except RobotError as e:  # a servo that refuses torque (a hardware error) is a fault
                self._fault_from(e)
        self._t_target = self.clock()

    def stop(self) -> None:
        """Leave ``safety.safe_state`` (torque_off | neutral | hold) and close the backend."""
        if self.mode == "closed":
            return
        try:
            if self.mode != "idle" or self._last is not None:
                self._leave_safe_state()
        finally:
            self.mode = "closed"
            try:
                self.backend.close()
            except RobotError as e:
                log.error("closing %s failed: %s", type(self.backend).__name__, e)

    def _leave_safe_state(self) -> None:
        safe = self.rig.safety.safe_state
        try:
            if safe == "neutral" and self.torque_on:
                self._ease_to_neutral()
        except BaseException:  # Ctrl-C or a fault while easing: torque off is the safe fallback
            self._torque_off_quietly()
            raise
        finally:
            if safe == "torque_off" or (safe == "neutral" and self.fault is not None
                                        and self.fault.action == "torque_off"):
                self._torque_off_quietly()

    def _ease_to_neutral(self, timeout_s: float = 10.0) -> None:
        t_end = self.clock() + timeout_s
        while self._last is not None and np.max(np.abs(self._last - self.neutral)) > 1e-4:
            if self.clock() > t_end or (self.fault is not None and self.fault.action == "torque_off"):
                break
            self.sleep(self.dt)
            refused = self.stats.nonfinite_commands
            self._step(self.neutral, self.clock())
            if self.stats.nonfinite_commands > refused:
                break  # the chain cannot compute the way home: the servos hold where they are

    def _torque_off_quietly(self) -> None:
        try:
            self.backend.disable_torque()
            self.torque_on = False
            self._torque_off_failure = None
        except KeyboardInterrupt:
            # A signal inside the torque-off transfer (a stop asked just as a run ends): it is
            # done again whole (the bus freed the port), then the interrupt goes on. Half done,
            # torque stayed on, or went off unconfirmed with a torque line that said otherwise.
            self._torque_off_quietly()
            raise
        except Exception as e:  # noqa: BLE001 - the bus may be gone; say so, keep closing
            # the fault policy tries, then the safe stop tries again: a bus that is gone fails
            # both times the same way, and the user needs to read it once
            if str(e) != self._torque_off_failure:
                log.error("could not disable torque: %s", e)
            else:
                log.debug("could not disable torque (again): %s", e)
            self._torque_off_failure = str(e)

    def _seed_from_state(self) -> None:
        states = self._read_checked()
        if states is None:
            self._last = self.neutral.copy()
            return
        pos = np.array([states[n].position if n in states else np.nan for n in self.names])
        self._last = np.where(np.isfinite(pos), pos, self.neutral)
        self._goal = np.clip(self._last, self.lo, self.hi)
        self._vel = np.zeros(len(self.names))

    # -- per frame --
    def send(self, targets: Mapping[str, float]) -> dict[str, float]:
        """Bound and write one frame of targets; see the class docstring for what is returned."""
        if self.mode == "closed":
            raise SafetyError("send() after the safety gate was closed")
        if self.mode == "idle":
            self.start()
        idx = {n: i for i, n in enumerate(self.names)}
        bad = np.zeros(len(self.names), dtype=bool)
        for name, value in targets.items():
            if name not in idx:
                raise UnknownServoError(f"no servo named {name!r} in {self.rig.path or 'the rig'}; "
                                        f"servos are {', '.join(self.names)}")
            i = idx[name]
            v = float(value)
            if math.isfinite(v):
                self._goal[i] = v
            else:
                bad[i] = True
        self.stats.count("nonfinite", bad)
        now = self.clock()
        self._t_target = now
        if self.mode == "watchdog":
            self.mode = "running"
        if self.mode == "fault":
            return self._step(self.neutral, now) if self.fault and self.fault.action == "neutral" else {}
        return self._step(self._goal, now)

    def send_array(self, q: ArrayLike) -> np.ndarray:
        """``send`` in servo order: ``q`` (n,) rad in ``servo_names`` order; returns what was
        written in that order, NaN everywhere when a latched fault sends nothing."""
        goal = np.asarray(q, dtype=float)
        if goal.shape != (len(self.names),):
            raise SafetyError(f"send_array: expected {len(self.names)} angles in servo order "
                              f"({', '.join(self.names)}), got shape {goal.shape}")
        sent = self.send(dict(zip(self.names, goal.tolist())))
        return np.array([sent.get(n, np.nan) for n in self.names])

    def tick(self) -> dict[str, float]:
        """Run the watchdog: no new target for ``safety.watchdog_ms`` -> the watchdog's policy
        (neutral: ease toward neutral one frame per tick under the same caps). While running, a
        backend with a bus watchdog (``KeepsAlive``) is asked to keep it fed, so a pause in the
        targets never stops the servos. Returns what was sent this tick, ``{}`` if nothing."""
        if self.mode not in ("running", "watchdog", "fault"):
            return {}
        now = self.clock()
        if self.mode == "running" and isinstance(self.backend, KeepsAlive):
            try:
                self.backend.keep_alive()
            except RobotError as e:
                self._fault_from(e, write_failed=True)
                return {}
        if self.mode == "running" and self._t_target is not None and \
                (now - self._t_target) * 1000.0 > self.rig.safety.watchdog_ms:
            action = self.rig.safety.fault_policy.get("watchdog", "neutral")
            self.stats.watchdog_trips += 1
            msg = (f"watchdog: no new target for {(now - self._t_target) * 1000.0:.0f} ms "
                   f"(> safety.watchdog_ms {self.rig.safety.watchdog_ms:g}) -> {action}")
            if action == "neutral":
                log.warning("%s", msg)
                self.mode = "watchdog"
            else:
                self._fault("watchdog", None, msg)
                return {}
        if self.mode == "watchdog" or (self.mode == "fault" and self.fault and self.fault.action == "neutral"):
            return self._step(self.neutral, now)
        return {}

    def clear_fault(self) -> None:
        """Resume after a latched fault: re-read the pose (the head may have sagged with torque
        off) and re-enable torque."""
        if self.mode != "fault":
            return
        self.fault = None
        self._seed_from_state()
        if self.fault is None:
            self.mode = "running"
            self.enable_torque()
            self._t_target = self._t_send = self.clock()

    def _step(self, goal: np.ndarray, now: float) -> dict[str, float]:
        assert self._last is not None
        if isinstance(self.backend, WatchdogStops):
            self._go_on_from(self.backend.watchdog_stops())
        if self._t_send is not None and now - self._t_send > 1.5 * self.dt:
            self._vel = np.zeros_like(self._vel)  # frames were missed: the servos have held the last goal
        dt = self.dt if self._t_send is None else min(max(now - self._t_send, 0.0), self.dt)
        g, c_lim = clip_limits(goal, self.lo, self.hi)
        g, c_con = project_constraints(g, self._a, self._b, self.lo, self.hi)
        if dt > 0:
            s, rc = limit_rate(g, self._last, self._vel, dt, self.caps)
        else:  # two frames at one instant: no time to move in
            s, rc = self._last.copy(), RateClipped(*(np.zeros(len(g), dtype=bool),) * 2)
        # (a non-finite s is refused below, not repaired: the repair would clip a -inf into its box)
        if self._a.size and np.isfinite(s).all() and np.any(self._a @ s < self._b - 1e-12):
            box_lo = np.maximum(self.lo, self._last - self.vmax * dt)
            box_hi = np.minimum(self.hi, self._last + self.vmax * dt)
            # A servo that started outside its limits (sagged with torque off) was put on the
            # nearest limit by this step; it stays there while the others repair the constraint.
            outside = box_lo > box_hi
            box_lo, box_hi = np.where(outside, s, box_lo), np.where(outside, s, box_hi)
            s2, c_rep = project_constraints(s, self._a, self._b, box_lo, box_hi)
            c_con = c_con | c_rep
            s = s2
        bad = ~np.isfinite(s)
        if bad.any():
            self._refuse_nonfinite(s, bad)
            return {}
        self.stats.count("limit", c_lim)
        self.stats.count("constraint", c_con)
        self.stats.count("velocity", rc.velocity)
        self.stats.count("acceleration", rc.acceleration & ~c_con)
        sent = {n: float(x) for n, x in zip(self.names, s)}
        try:
            self.backend.write_targets(sent)
        except RobotError as e:
            self._fault_from(e, write_failed=True)
            return {}
        if dt > 0:
            self._vel = (s - self._last) / dt
        self._last = s
        self._t_send = now
        self.stats.frames += 1
        if self.stats.frames % self.check_every == 0:
            self._read_checked()
        return sent

    def _go_on_from(self, stopped: Mapping[str, float]) -> None:
        """Servos their own Bus Watchdog stopped (the backend recovered them, each goal now where
        it stopped): the rate limiter steps on from there, at rest, under the same caps."""
        assert self._last is not None
        for name, position in stopped.items():
            i = self.names.index(name)
            self._last[i] = min(max(position, self.lo[i]), self.hi[i])
            self._vel[i] = 0.0

    def _refuse_nonfinite(self, s: np.ndarray, bad: np.ndarray) -> None:
        """The command this step computed is not a number for some servos: a fault inside the
        chain (the targets were checked on the way in). Nothing of the frame is written (the
        other servos' values came from the same computation, and writing only some could break a
        cross-joint constraint), the servos keep the last command the gate checked, and a
        ``nonfinite`` fault (``hold`` unless the policy says otherwise) is latched."""
        self.stats.nonfinite_commands += 1
        names = [self.names[i] for i in np.flatnonzero(bad)]
        what = ", ".join(f"{n} {float(s[i])!r}" for n, i in zip(names, np.flatnonzero(bad)))
        self._fault("nonfinite", names[0] if len(names) == 1 else None,
                    f"the safety chain computed a non-finite command ({what} rad): not written, the servos "
                    f"keep the last checked command; this is a bug in nsa, please report it", write_failed=True)

    # -- faults --
    def _read_checked(self) -> dict[str, ServoState] | None:
        try:
            states = self.backend.read_state()
        except RobotError as e:
            self._fault_from(e)
            return None
        for name in sorted(self.degraded & set(states)):
            if self.mode == "running":
                self._rejoin(name, states[name])
        tmax = self.rig.safety.max_temperature_c
        for name in self.names:
            st = states.get(name)
            if st is None:
                continue
            for kind in fault_kinds(st.hardware_error):
                self._fault(kind, name, f"{self._who(name)} reports hardware error '{kind}' "
                                        f"(bits 0x{st.hardware_error:02X}): {_REMEDY.get(kind, _REMEDY['hardware'])}; "
                                        f"then reboot it (nsa servo reboot --id {self._ids[name]})")
                return states
            if st.temperature > tmax:
                self._fault("overheating", name, f"{self._who(name)} at {st.temperature:.1f} degC, above "
                                                 f"safety.max_temperature_c {tmax:g}: {_REMEDY['overheating']}")
                return states
        return states

    def _who(self, name: str) -> str:
        return f"servo {name} (id {self._ids[name]})"

    def _fault_from(self, e: RobotError, *, write_failed: bool = False) -> None:
        kind = getattr(e, "kind", None) or "comm"
        self._fault(kind, getattr(e, "servo", None), str(e), write_failed=write_failed)

    def _rejoin(self, name: str, state: ServoState) -> None:
        """A lost servo answers again: torque on where it is, and it follows the show again from
        there under the same caps."""
        i = self.names.index(name)
        if not math.isfinite(state.position):  # no pose to rejoin from yet: it waits for one
            log.debug("%s answers again but its position reads %r; it waits", self._who(name), state.position)
            return
        try:
            self.backend.enable_torque([name])
        except RobotError as e:
            log.warning("%s answers again but cannot take torque: %s", self._who(name), e)
            return
        self.degraded.discard(name)
        self._last[i] = min(max(state.position, self.lo[i]), self.hi[i])  # type: ignore[index]
        self._vel[i] = 0.0
        log.warning("%s answers again: torque on, it rejoins the show from where it is", self._who(name))

    def _fault(self, kind: str, servo: str | None, message: str, *, write_failed: bool = False) -> None:
        if kind == "comm" and servo is not None and servo in self.rig.safety.continue_without:
            if servo not in self.degraded:  # its loss leaves the others playing (degraded)
                self.degraded.add(servo)
                event = FaultEvent(self.clock(), kind, servo, "continue",
                                   f"{message} -> the others go on without it (safety.continue_without)")
                self.stats.faults.append(event)
                log.warning("%s fault: %s", kind, event.message)
            return
        action = self.rig.safety.fault_policy.get(kind, _DEFAULT_ACTION.get(kind, "torque_off"))
        if self.mode == "fault" and self.fault is not None:
            # Latched already: only a stricter action changes anything, and a neutral ease that
            # cannot be written falls back to torque off.
            if write_failed and self.fault.action == "neutral":
                action = "torque_off"
            if _SEVERITY[action] <= _SEVERITY[self.fault.action]:
                return
        self.fault = FaultEvent(self.clock(), kind, servo, action, message)
        self.stats.faults.append(self.fault)
        self.mode = "fault"
        log.error("%s fault: %s -> %s", kind, message, action)
        if action == "torque_off":
            self._torque_off_quietly()


_SEVERITY = {"hold": 0, "neutral": 1, "torque_off": 2}
# Fault kinds whose action is not torque_off when safety.fault_policy does not name them: a
# non-finite command is refused before the bus, so the servos can safely keep the last one
# (torque off would drop the head for a fault of the software, not of the servos).
_DEFAULT_ACTION = {"nonfinite": "hold"}
_REMEDY = {
    "overheating": "let it cool, and look for a jammed part or a load too heavy for it",
    "overload": "something blocks the part, or the load needs more torque than the servo has",
    "input_voltage": "check the supply voltage at the servo against its rating",
    "electrical_shock": "check the wiring and the power supply: the motor circuit failed",
    "encoder": "its position sensor failed; the servo may need replacing",
    "hardware": "read its Hardware Error Status in the e-Manual",
}
