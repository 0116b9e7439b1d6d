"""Motion the live path makes itself: idle motion between events, and the cross-fade that joins
one source of motion to the next (no jumps, whatever the sources).
"""

from __future__ import annotations

import numpy as np

from nsa.live.config import LiveConfig


class IdleMotion:
    """Neutral pose plus a slow breathing sway and random blinks, per frame (deterministic)."""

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

    def _draw(self, t: int) -> int:
        return t + int(self._rng.uniform(*self._every) * self.fps)

    def pose(self, t: int) -> np.ndarray:
        if not self.enabled:
            return self.neutral
        phase = 2 * np.pi * t / (self._period * self.fps)
        np.multiply(self._breath, 0.5 * (1 - np.cos(phase)), out=self._out)
        self._out += self.neutral
        k = t - self._next_blink
        if 0 <= k < self._blink_len:
            w = np.sin(np.pi * (k + 0.5) / self._blink_len)  # close and reopen
            self._out[self._blink_mask] += w * (self._blink - self.neutral)[self._blink_mask]
        elif k >= self._blink_len:
            self._next_blink = self._draw(t)
        return self._out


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
