"""Servo trajectories the head can follow: plan within speed and acceleration caps before the gate.

The synthesised servo targets often ask for more than the servos give (a 4–5 Hz laugh on the
jaw, a sneeze's jerk on the neck). Left to the safety gate, the gate's rate limiter shapes the
motion: it trails the target and lands late on every peak. Planning first gives the motion the
servos *can* perform that is closest to the target, and the gate stays the backstop.

``plan_offline``: the least-squares projection of the whole target (T, n) onto the set of
trajectories with ``|Δx| ≤ v·dt``, ``|Δ²x| ≤ a·dt²`` and the joint limits, by ADMM on banded
normal equations (one factorisation for all servos). A least-squares fit over the whole clip is
symmetric in time, so peaks keep their timing (no filter lag); where a peak cannot be reached it
is shaved, not delayed. ``CausalPlanner``: the same projection over a receding window of
``lookahead`` frames from the last planned state (model-predictive: the first frame is kept), for
the live path, which can see only ``lookahead`` frames ahead. Pure numpy/scipy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_solve_banded, cholesky_banded

from nsa.errors import InputError

#: Fraction of each cap the planner uses: the gate's own rate limiter (which brakes toward every
#: goal as if it had to stop there) then has headroom and stays a backstop. At 0.5 two corpus cry
#: takes still had 1-2 acceleration clips (1.9 per minute over 16 takes); at 0.4 none, on corpus
#: takes and real clips alike (docs/results/motion_plan.md).
DEFAULT_MARGIN = 0.4
ADMM_SLACK = 0.95
#: ``plan_offline`` solves as many servos together as keep each of the ADMM's dozen working arrays
#: within this many numbers (256 kB), one at a time past it: a ten-minute clip's plan then holds
#: arrays of one servo column, not of all 18 (100 MB), while a short clip's servos still share each
#: call (one at a time, a 300-frame plan of 5 servos took 1.2 s instead of 0.4 s, load 9).
ADMM_BLOCK = 1 << 15


@dataclass(frozen=True)
class Caps:
    """Per-servo caps, arrays (n,): speed rad/s, acceleration rad/s², limits rad."""

    max_speed: np.ndarray
    max_accel: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def of(cls, max_speed, max_accel, lo, hi) -> Caps:
        arrs = [np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in (max_speed, max_accel, lo, hi)]
        arrs = list(np.broadcast_arrays(*arrs))
        if np.any(arrs[0] <= 0) or np.any(arrs[1] <= 0) or np.any(arrs[2] > arrs[3]):
            raise InputError("caps need max_speed > 0, max_accel > 0 and lo <= hi", field="caps")
        return cls(*(a.copy() for a in arrs))

    @classmethod
    def from_servos(cls, servos) -> Caps:
        """From a rig's servo configs (``robot.config.ServoConfig``: max_speed, max_accel, min, max)."""
        return cls.of([s.max_speed for s in servos], [s.max_accel for s in servos],
                      [s.min for s in servos], [s.max for s in servos])

    def scaled(self, margin: float) -> Caps:
        return Caps(self.max_speed * margin, self.max_accel * margin, self.lo, self.hi)


# The first and second difference operators' stencils: row i of D has c[a] at column i + a.
_D1, _D2 = (-1.0, 1.0), (1.0, -2.0, 1.0)


def _difference_gram(T: int, w1: float, w2: float) -> np.ndarray:
    """Upper banded form (3, T) of ``I + w1 D1ᵀD1 + w2 D2ᵀD2`` (D1, D2: first/second differences),
    built on the band alone: (DᵀD)[i + a, i + b] collects c[a]·c[b] from each of D's rows i. (The
    T x T matrices this was once read off cost T² memory and T³ time: 6.4 GB and minutes for a
    3.5-minute clip, out of memory for ten.) Every term is a small integer times a weight, so the
    band is exactly the dense product's."""
    ab = np.zeros((3, T))
    ab[2] = 1.0
    for w, c in ((w1, _D1), (w2, _D2)):
        rows = T - len(c) + 1
        if rows <= 0:
            continue
        for a in range(len(c)):
            for b in range(a, len(c)):
                ab[2 - (b - a), b:b + rows] += w * c[a] * c[b]
    return ab


def _check(target: np.ndarray, caps: Caps) -> np.ndarray:
    q = np.asarray(target, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != caps.max_speed.size:
        raise InputError(f"expected targets (T, {caps.max_speed.size}), got {q.shape}", field="targets")
    if not np.isfinite(q).all():
        raise InputError("targets contain NaN or inf", field="targets")
    return q


def _project(q: np.ndarray, caps: Caps, dt: float, x_prev: np.ndarray | None,
             v_prev: np.ndarray | None, iterations: int, columns: int | None = None) -> np.ndarray:
    """ADMM for min ½‖x − q‖² s.t. the caps, optionally continuing from (x_prev, v_prev).

    The boundary state enters as a frame prepended to the variables and pinned by the box.
    ``columns``: servos solved together (None: all). The problem is separable by servo and every
    operation is per element or per column (the banded solve runs one column at a time), so the
    plan is the same bit for bit; one at a time, a long clip's ADMM holds a dozen arrays of one
    column each instead of a dozen of all servos (``plan_offline``); the live planner's few-frame
    windows solve all at once (one call per iteration instead of one per servo)."""
    T, n = q.shape
    pinned = x_prev is not None
    if pinned:
        x0 = np.asarray(x_prev, dtype=np.float64)
        xm1 = x0 - (np.zeros(n) if v_prev is None else np.asarray(v_prev)) * dt
        q = np.vstack([xm1, x0, q])
    N = len(q)
    # ADMM stops a few per cent outside its bounds: solve inside them so that the exact pass
    # at the end (enforce) has nothing to clip, since a clip at full speed is never made up.
    vb, ab = ADMM_SLACK * caps.max_speed * dt, ADMM_SLACK * caps.max_accel * dt * dt
    # The penalty: at 1 the ADMM was still 0.04 rad from the converged plan of a shaved 6-frame
    # bump after 400 iterations (its peak 2 frames late); at 10 it is within 1e-4 rad.
    rho = 10.0
    # Columns in units of each servo's step bound: every speed bound is 1, so one Gram matrix
    # (one factorisation) serves all servos.
    scale = vb
    gram = _difference_gram(N, rho, rho)
    gram[-1] += rho  # the box block: I
    chol = cholesky_banded(gram, lower=False)
    z3 = np.empty((N, n))
    step = n if columns is None else columns
    for j in range(0, n, step):
        c = slice(j, j + step)
        lo, hi = np.broadcast_to(caps.lo[c], (N, len(caps.lo[c]))).copy(), \
            np.broadcast_to(caps.hi[c], (N, len(caps.hi[c]))).copy()
        if pinned:
            lo[:2] = hi[:2] = q[:2, c]
        z3[:, c] = _admm(q[:, c] / scale[c], lo / scale[c], hi / scale[c], ab[c] / vb[c], chol, rho, iterations)
    out = enforce(z3 * scale, caps, dt)  # exact feasibility after the (approximate) ADMM
    return out[2:] if pinned else out


def _admm(y: np.ndarray, lo_s: np.ndarray, hi_s: np.ndarray, b2: np.ndarray, chol: np.ndarray, rho: float,
          iterations: int) -> np.ndarray:
    """The ADMM iterations on servo columns ``y`` (N, k) in units of their step bound (so every
    speed bound is 1): the last box-feasible iterate."""
    N, k = y.shape
    b1 = np.ones(k)
    x = np.clip(y, lo_s, hi_s)
    z1, z2, z3 = np.diff(x, axis=0), np.diff(x, n=2, axis=0), x.copy()
    u1, u2, u3 = np.zeros_like(z1), np.zeros_like(z2), np.zeros_like(z3)
    for _ in range(iterations):
        rhs = y + rho * (_d1t(z1 - u1, N) + _d2t(z2 - u2, N) + (z3 - u3))
        x = cho_solve_banded((chol, False), rhs)
        d1, d2 = np.diff(x, axis=0), np.diff(x, n=2, axis=0)
        z1 = np.clip(d1 + u1, -b1, b1)
        z2 = np.clip(d2 + u2, -b2, b2)
        z3 = np.clip(x + u3, lo_s, hi_s)
        u1 += d1 - z1
        u2 += d2 - z2
        u3 += x - z3
    return z3


def _d1t(r: np.ndarray, N: int) -> np.ndarray:
    """D1ᵀ r for first differences (r: (N-1, n))."""
    out = np.zeros((N,) + r.shape[1:])
    out[1:] += r
    out[:-1] -= r
    return out


def _d2t(r: np.ndarray, N: int) -> np.ndarray:
    """D2ᵀ r for second differences (r: (N-2, n))."""
    out = np.zeros((N,) + r.shape[1:])
    out[2:] += r
    out[1:-1] -= 2 * r
    out[:-2] += r
    return out


def braking_step(room: np.ndarray, ab: np.ndarray) -> np.ndarray:
    """The largest step (per frame) from which braking by ``ab`` per frame² still stops within
    ``room``, exact for whole frames: d + (d − ab) + … + (d − n·ab) ≤ room (the discrete rule
    the safety gate brakes by, ``robot.safety.stopping_speed``, which the core cannot import)."""
    r = np.maximum(room, 0.0)
    n = np.floor((np.sqrt(1.0 + 8.0 * r / ab) - 1.0) / 2.0)
    return (r + ab * n * (n + 1) / 2.0) / (n + 1)


def enforce(x: np.ndarray, caps: Caps, dt: float) -> np.ndarray:
    """One forward pass that makes ``x`` (T, n) exactly feasible: each step is clipped to the
    acceleration window, the speed cap and the step from which the servo can still stop inside
    its limits (so the limits never have to stop it dead); a no-op on a trajectory that already
    is feasible, up to rounding. The first step's velocity is free (the state before is unknown)."""
    x = np.array(x, dtype=np.float64)
    v = np.zeros(x.shape[1])
    vb, ab = caps.max_speed * dt, caps.max_accel * dt * dt
    x[0] = np.clip(x[0], caps.lo, caps.hi)
    for t in range(1, len(x)):
        d = x[t] - x[t - 1]
        if t > 1:
            d = np.clip(d, v - ab, v + ab)
        up = np.minimum(vb, braking_step(caps.hi - x[t - 1], ab))
        down = np.minimum(vb, braking_step(x[t - 1] - caps.lo, ab))
        d = np.clip(d, -down, up)
        x[t] = np.clip(x[t - 1] + d, caps.lo, caps.hi)
        v = x[t] - x[t - 1]
    return x


def plan_offline(targets: np.ndarray, caps: Caps, dt: float, *, start: np.ndarray | None = None,
                 margin: float = DEFAULT_MARGIN, iterations: int = 400, block: int = ADMM_BLOCK) -> np.ndarray:
    """The trajectory (T, n) closest to ``targets`` (least squares) within ``margin`` × the caps.

    ``start`` (n,): the pose the servos rest at before frame 0 (at zero velocity), e.g. the
    rig's neutral; the plan then leaves it within the caps instead of jumping to frame 0.
    ``block``: numbers per ADMM working array (``ADMM_BLOCK``); the plan does not depend on it."""
    q = _check(targets, caps)
    if start is None and len(q) < 2:
        return np.clip(q, caps.lo, caps.hi)
    x0 = None if start is None else np.clip(np.asarray(start, dtype=np.float64), caps.lo, caps.hi)
    return _project(q, caps.scaled(margin), dt, x0, None if x0 is None else np.zeros_like(x0), iterations,
                    columns=max(1, block // (len(q) + 2)))


class CausalPlanner:
    """Receding-horizon planning for the live path: ``push(target)`` -> the next planned frame.

    Each call solves the offline projection over the last ``lookahead`` + 1 targets received,
    starting from the planned state of the previous output, and emits its first frame: output t is
    decided when target t + ``lookahead`` has arrived, so a caller that must not add latency feeds
    targets ``lookahead`` frames early (the fixed-lag synthesiser already has them)."""

    def __init__(self, caps: Caps, dt: float, lookahead: int = 6, *, margin: float = DEFAULT_MARGIN,
                 iterations: int = 60):
        if lookahead < 0:
            raise InputError(f"lookahead must be >= 0, got {lookahead}", field="lookahead")
        self.caps, self.dt, self.lookahead = caps.scaled(margin), dt, lookahead
        self.iterations = iterations
        self.reset()

    def reset(self) -> None:
        self._buf: list[np.ndarray] = []
        self._x: np.ndarray | None = None
        self._v: np.ndarray | None = None

    def _emit(self) -> np.ndarray:
        window = np.stack(self._buf[:self.lookahead + 1])
        if self._x is None:
            x = np.clip(window[0], self.caps.lo, self.caps.hi)
            self._v = np.zeros_like(x)
        else:
            x = _project(window, self.caps, self.dt, self._x, self._v, self.iterations)[0]
            self._v = (x - self._x) / self.dt
        self._x = x
        self._buf.pop(0)
        return x

    def push(self, target: np.ndarray) -> np.ndarray | None:
        """Feed target t; returns planned frame t − lookahead (None while filling)."""
        self._buf.append(_check(np.asarray(target)[None], self.caps)[0])
        return self._emit() if len(self._buf) > self.lookahead else None

    def flush(self) -> np.ndarray:
        """The remaining planned frames (k, n), then reset."""
        out = []
        while self._buf:
            out.append(self._emit())
        self.reset()
        return np.array(out).reshape(-1, self.caps.max_speed.size)
