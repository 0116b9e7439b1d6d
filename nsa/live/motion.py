"""Motion the live path makes itself: idle motion between events, the cross-fade that joins
one source of motion to the next (no jumps, whatever the sources), and the causal planner that
keeps the frames it sends within the servos' speed and acceleration caps.
"""

from __future__ import annotations

import numpy as np

from nsa.live.config import LiveConfig
from nsa.motion.plan import Caps, braking_step

#: Fraction of each cap the live follower uses. The gate brakes toward every goal as if it had to
#: stop there, so it trails a goal moving at more than ``max_accel·dt`` per frame and then needs
#: acceleration to catch up: through the real gate, a 5 Hz full-range square wave on every servo
#: of the default rig (tests/nsa/live/test_live_plan.py) gets 2-5 acceleration clips in 6 s at
#: 0.5 of the caps and none at 0.4.
LIVE_MARGIN = 0.4


class IdleMotion:
    """Neutral pose plus a slow breathing sway and random blinks, per frame (deterministic: the
    blink times come from ``seed`` and the frames ``pose`` is called on)."""

    def __init__(self, names: tuple[str, ...], neutral: np.ndarray, cfg: LiveConfig, fps: float):
        self.fps = fps
        self.neutral = np.asarray(neutral, dtype=float)
        self.enabled = cfg.idle
        idx = {n: i for i, n in enumerate(names)}
        self._breath = np.zeros(len(names))
        for n, amp in cfg.breath.items():
            if n in idx:
                self._breath[idx[n]] = amp
        self._blink = self.neutral.copy()
        self._blink_mask = np.zeros(len(names), dtype=bool)
        for n, v in cfg.blink.items():
            if n in idx:
                self._blink[idx[n]] = v
                self._blink_mask[idx[n]] = True
        self._period = cfg.breath_period_s
        self._blink_len = max(1, int(round(cfg.blink_s * fps)))
        self._every = cfg.blink_every_s
        self._rng = np.random.default_rng(cfg.seed)
        self._next_blink = self._draw(0)
        self._out = self.neutral.copy()
        self._t: int | None = None
        self._levels = (0.0, 0.0)

    def _draw(self, t: int) -> int:
        return t + int(self._rng.uniform(*self._every) * self.fps)

    def pose(self, t: int) -> np.ndarray:
        self._t = t
        if not self.enabled:
            self._levels = (0.0, 0.0)
            return self.neutral
        phase = 2 * np.pi * t / (self._period * self.fps)
        breath = 0.5 * (1 - np.cos(phase))
        np.multiply(self._breath, breath, out=self._out)
        self._out += self.neutral
        blink = 0.0
        k = t - self._next_blink
        if 0 <= k < self._blink_len:
            w = np.sin(np.pi * (k + 0.5) / self._blink_len)  # close and reopen
            self._out[self._blink_mask] += w * (self._blink - self.neutral)[self._blink_mask]
            blink = float(w)
        elif k >= self._blink_len:
            self._next_blink = self._draw(t)
        self._levels = (float(breath), blink)
        return self._out

    def levels(self, t: int) -> tuple[float, float]:
        """Frame ``t``'s (breath, blink), each 0..1: how far the breathing sway and the blink are
        from neutral, the same for every channel they move; what a blendshape stream shows of
        the same idle (``nsa.live.stream.ChannelIdle``). Frame ``t``'s pose is computed if it was
        not the last one (``pose`` is idempotent for a repeated ``t``), so the blink times stay
        those of the frames the head idles on."""
        if t != self._t:
            self.pose(t)
        return self._levels


class Blend:
    """Cross-fade from a frozen pose to a moving target over n frames (smoothstep weights)."""

    def __init__(self, n_servos: int):
        self._from = np.zeros(n_servos)
        self._k = 0
        self._n = 0
        self._out = np.zeros(n_servos)

    def start(self, from_pose: np.ndarray, n_frames: int) -> None:
        self._from[:] = from_pose
        self._k, self._n = 0, max(1, int(n_frames))

    def apply(self, target: np.ndarray) -> np.ndarray:
        if self._k >= self._n:
            self._out[:] = target
            return self._out
        self._k += 1
        x = self._k / self._n
        w = x * x * (3 - 2 * x)
        np.multiply(self._from, 1 - w, out=self._out)
        self._out += w * target
        return self._out


class CapFollower:
    """Causal planning for the live path: each frame moves toward its target as fast as
    ``margin`` × the caps allow while it can still stop on the target (an acceleration-limited,
    time-optimal follower in joint space), and always able to stop inside the joint limits.

    The safety gate brakes toward every goal it is sent as if it had to stop there, so a
    trajectory at its full caps still trips it; at ``margin`` (``LIVE_MARGIN``) the gate has
    headroom and stays the backstop instead of shaping the motion. Unlike the offline plan it cannot see ahead: a peak the servo cannot reach in time
    is reached late by the few frames the caps need, where the offline plan shaves it on time.
    O(servos) per frame, no allocation.
    """

    def __init__(self, caps: Caps, dt: float, margin: float = LIVE_MARGIN):
        c = caps.scaled(margin)
        self._vb, self._ab = c.max_speed * dt, c.max_accel * dt * dt
        self._lo, self._hi = c.lo, c.hi
        self._x: np.ndarray | None = None
        self._step = np.zeros_like(self._vb)

    def reset(self, pose: np.ndarray | None = None) -> None:
        """Start from ``pose`` at rest (None: from the next target)."""
        self._x = None if pose is None else np.clip(np.asarray(pose, dtype=float), self._lo, self._hi)
        self._step[:] = 0.0

    def step(self, target: np.ndarray) -> np.ndarray:
        """The next planned frame (rad) toward ``target`` (rad, caps order)."""
        q = np.clip(np.asarray(target, dtype=float), self._lo, self._hi)
        if self._x is None:
            self._x = q.copy()
            return self._x.copy()
        x, v, ab = self._x, self._step, self._ab
        e = q - x
        d = np.sign(e) * np.minimum(self._vb, braking_step(np.abs(e), ab))
        d = np.clip(d, v - ab, v + ab)
        up = np.minimum(self._vb, braking_step(self._hi - x, ab))
        down = np.minimum(self._vb, braking_step(x - self._lo, ab))
        d = np.clip(d, -down, up)
        x += d
        np.clip(x, self._lo, self._hi, out=x)
        self._step = d
        return x.copy()
