"""The four actions as control scripts: one articulatory state per instant that drives both the
face (action units, head) and the voice (excitation, f0).

A script is sampled on a fine grid (``CTRL_RATE``); the face reads it ``lag_s`` ahead of the
voice (the jaw opens before the vowel sounds) and the voice at audio rate. Each function draws
its own take-to-take variation from ``rng``; the temporal structure follows the issue:
laugh (3-8 'h'+'ah' bursts at ~4-5 /s, decaying, ending in an inhale; smile and squint held),
cry (irregular sobs, pitch wobble, gasping inhalations; corners down, inner brows up),
sneeze (rising 'ah-ah' inhale with the eyes closing, explosive burst, head jerk, fast closure),
yawn (slow wide opening over 1.5-4 s on a long inhale, low descending voiced exhale, lids
closing, brows up).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from nsa.corpus.face import AU_NAMES
from nsa.corpus.performer import Performer

CTRL_RATE = 240.0
VOICE_KEYS = ("voicing", "f0_rel", "aspiration", "frication", "inhale")
HEAD_KEYS = ("pitch", "yaw", "roll", "tx", "ty", "tz")


@dataclass
class Script:
    """Control tracks on a ``CTRL_RATE`` grid of ``n`` samples (all keys of AU_NAMES,
    VOICE_KEYS and HEAD_KEYS), plus the phase boundaries for documentation and tests."""

    n: int
    tracks: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[tuple[str, float, float]] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return self.n / CTRL_RATE

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.n) / CTRL_RATE

    def add(self, key: str, values: np.ndarray) -> None:
        self.tracks[key] = self.tracks[key] + values

    def hold_max(self, key: str, values: np.ndarray) -> None:
        self.tracks[key] = np.maximum(self.tracks[key], values)


def _new(duration: float) -> Script:
    n = int(np.ceil(duration * CTRL_RATE))
    s = Script(n)
    for k in AU_NAMES + VOICE_KEYS + HEAD_KEYS:
        s.tracks[k] = np.zeros(n)
    s.tracks["f0_rel"] = np.ones(n)
    return s


def env(t: np.ndarray, on: float, off: float, attack: float, release: float) -> np.ndarray:
    """Raised-cosine envelope: 0 before ``on``, rises over ``attack``, 1 until ``off``, falls
    over ``release``."""
    up = np.clip((t - on) / max(attack, 1e-6), 0.0, 1.0)
    down = np.clip((t - off) / max(release, 1e-6), 0.0, 1.0)
    return 0.5 * (1 - np.cos(np.pi * up)) * 0.5 * (1 + np.cos(np.pi * down))


def _smooth_noise(rng: np.random.Generator, n: int, rate_hz: float, sd: float) -> np.ndarray:
    """Band-limited random wander: knots at ``rate_hz`` joined by cubic-ish interpolation."""
    k = max(2, int(n / CTRL_RATE * rate_hz) + 2)
    knots = rng.normal(0.0, sd, k)
    x = np.linspace(0, k - 1, n)
    i = np.minimum(x.astype(int), k - 2)
    f = x - i
    f = f * f * (3 - 2 * f)
    return knots[i] * (1 - f) + knots[i + 1] * f


def _common(s: Script, perf: Performer, rng: np.random.Generator) -> None:
    """What every take has whatever the action: head drift, breathing-level jitter, blinks."""
    n, t = s.n, s.t
    for k, sd in (("pitch", 0.012), ("yaw", 0.015), ("roll", 0.008)):
        s.add(k, _smooth_noise(rng, n, 1.5, sd))
    for k in ("tx", "ty", "tz"):
        s.add(k, _smooth_noise(rng, n, 1.0, 1.5))
    for k in AU_NAMES:
        s.add(k, np.abs(_smooth_noise(rng, n, 3.0, 0.02)))
    for tb in rng.uniform(0, s.duration, rng.poisson(perf.blink_rate * s.duration)):
        s.hold_max("lid_close", 0.95 * env(t, tb, tb + 0.05, 0.06, 0.1))


def laugh(perf: Performer, rng: np.random.Generator) -> Script:
    n_bursts = int(rng.integers(3, 9))
    rate = perf.laugh_rate * rng.uniform(0.9, 1.1)
    pre, post = rng.uniform(0.25, 0.45), rng.uniform(0.25, 0.45)
    times = np.cumsum(np.r_[0.0, rng.normal(1.0, 0.07, n_bursts - 1).clip(0.8, 1.25) / rate]) + pre
    end_bursts = times[-1] + 0.6 / rate
    inhale_on, inhale_len = end_bursts + rng.uniform(0.05, 0.15), rng.uniform(0.3, 0.5)
    s = _new(inhale_on + inhale_len + post)
    t = s.t
    decay = rng.uniform(0.72, 0.9)
    f0_start = rng.uniform(1.6, 2.0)
    smile = env(t, pre - 0.2, inhale_on + inhale_len, 0.3, 0.4)
    s.hold_max("lip_corner_pull", rng.uniform(0.7, 1.0) * smile)
    s.hold_max("cheek_raise", rng.uniform(0.55, 0.9) * smile)
    s.hold_max("squint", rng.uniform(0.4, 0.75) * smile)
    s.hold_max("brow_raise", rng.uniform(0.0, 0.3) * smile)
    throw = np.zeros(s.n)
    for i, tb in enumerate(times):
        a = decay ** i * rng.uniform(0.9, 1.1)
        h = rng.uniform(0.03, 0.05)
        ah_off = tb + rng.uniform(0.5, 0.62) / rate
        s.add("aspiration", 0.7 * a * env(t, tb, tb + h, 0.01, 0.03))
        v = a * env(t, tb + h, ah_off, 0.02, 0.04)
        s.hold_max("voicing", v)
        f0 = f0_start * 0.97 ** i * (1.0 - 0.1 * np.clip((t - tb) * rate, 0, 1))
        s.tracks["f0_rel"] = np.where(v > 1e-3, f0, s.tracks["f0_rel"])
        s.hold_max("jaw_open", rng.uniform(0.35, 0.6) * a * env(t, tb - 0.01, ah_off - 0.03, 0.06, 0.07))
        s.hold_max("lid_close", 0.12 * a * env(t, tb, ah_off, 0.04, 0.06))
        throw += a * env(t, tb, ah_off, 0.04, 0.1)
        s.events.append(("burst", float(tb), float(ah_off)))
    g = perf.head_gain
    s.add("pitch", -g * rng.uniform(0.1, 0.22) * env(t, pre, inhale_on, 0.8, 0.6))
    s.add("pitch", -g * 0.02 * throw)
    s.add("ty", g * 1.5 * throw)
    s.add("inhale", rng.uniform(0.3, 0.5) * env(t, inhale_on, inhale_on + inhale_len - 0.1, 0.05, 0.1))
    s.hold_max("jaw_open", 0.25 * env(t, inhale_on, inhale_on + inhale_len - 0.1, 0.05, 0.15))
    s.events.append(("inhale", float(inhale_on), float(inhale_on + inhale_len)))
    _common(s, perf, rng)
    return s


def cry(perf: Performer, rng: np.random.Generator) -> Script:
    n_sobs = int(rng.integers(3, 8))
    pre, post = rng.uniform(0.25, 0.45), rng.uniform(0.25, 0.45)
    gaps = rng.gamma(4.0, 0.14, n_sobs).clip(0.3, 1.0)
    lens = rng.uniform(0.2, 0.45, n_sobs)
    starts = pre + np.cumsum(np.r_[0.0, (lens + gaps)[:-1]])
    s = _new(starts[-1] + lens[-1] + gaps[-1] + post)
    t = s.t
    sad = env(t, pre - 0.3, s.duration - post, 0.4, 0.4)
    s.hold_max("lip_corner_depress", rng.uniform(0.6, 0.95) * sad)
    s.hold_max("inner_brow_raise", rng.uniform(0.6, 0.95) * sad)
    s.hold_max("brow_lower", rng.uniform(0.25, 0.5) * sad)
    s.hold_max("squint", rng.uniform(0.35, 0.6) * sad)
    s.hold_max("upper_lip_raise", rng.uniform(0.15, 0.4) * sad)
    wobble_hz = rng.uniform(5.0, 8.0)
    f0_base = rng.uniform(1.3, 1.6)
    wobble = 1 + rng.uniform(0.06, 0.1) * np.sin(2 * np.pi * wobble_hz * t + rng.uniform(0, 6.3)) \
        + _smooth_noise(rng, s.n, 4.0, 0.04)
    tremble = np.zeros(s.n)
    for on, ln, gap in zip(starts, lens, gaps):
        a = rng.uniform(0.6, 1.0)
        v = a * env(t, on, on + ln, 0.05, 0.08)
        s.hold_max("voicing", v)
        s.tracks["f0_rel"] = np.where(v > 1e-3, f0_base * wobble * (1 - 0.08 * (t - on) / ln), s.tracks["f0_rel"])
        s.add("aspiration", 0.25 * v)
        s.hold_max("jaw_open", rng.uniform(0.25, 0.45) * a * env(t, on - 0.02, on + ln - 0.04, 0.07, 0.1))
        s.hold_max("lip_stretch", rng.uniform(0.2, 0.5) * a * env(t, on, on + ln, 0.06, 0.1))
        s.hold_max("lid_close", rng.uniform(0.15, 0.35) * env(t, on, on + ln, 0.08, 0.15))
        tremble += v
        s.events.append(("sob", float(on), float(on + ln)))
        # Gasping inhalation(s) in the gap: short, noisy, sometimes doubled.
        g_on = on + ln + rng.uniform(0.04, 0.1)
        for _ in range(1 + int(rng.random() < 0.4)):
            g_len = min(rng.uniform(0.1, 0.22), max(0.06, gap - 0.1))
            s.add("inhale", rng.uniform(0.4, 0.7) * env(t, g_on, g_on + g_len, 0.02, 0.05))
            s.hold_max("jaw_open", 0.2 * env(t, g_on, g_on + g_len, 0.03, 0.06))
            s.events.append(("gasp", float(g_on), float(g_on + g_len)))
            g_on += g_len + 0.05
    gh = perf.head_gain
    s.add("pitch", gh * rng.uniform(0.04, 0.1) * sad)
    s.add("pitch", gh * 0.015 * tremble * np.sin(2 * np.pi * wobble_hz * t))
    s.add("roll", gh * rng.uniform(-0.05, 0.05) * sad)
    _common(s, perf, rng)
    return s


def sneeze(perf: Performer, rng: np.random.Generator) -> Script:
    pre, post = rng.uniform(0.2, 0.4), rng.uniform(0.25, 0.45)
    n_ah = int(rng.choice([1, 2, 2, 3]))
    build = rng.uniform(0.6, 1.3)
    hold = rng.uniform(0.05, 0.2)
    burst = rng.uniform(0.12, 0.25)
    tail = rng.uniform(0.2, 0.4)
    b_on = pre + build + hold
    s = _new(b_on + burst + tail + post)
    t = s.t
    ramp = np.clip((t - pre) / build, 0, 1) * (t < b_on)
    # 'ah-ah': voiced-ish ingressive syllables of rising pitch and loudness.
    seg = build / n_ah
    for i in range(n_ah):
        on = pre + i * seg
        v = (0.3 + 0.4 * (i + 1) / n_ah) * env(t, on + 0.05, on + seg - 0.08, 0.05, 0.06)
        s.hold_max("voicing", v)
        s.tracks["f0_rel"] = np.where(v > 1e-3, 1.1 + 0.4 * ramp, s.tracks["f0_rel"])
        s.add("inhale", 0.5 * v)
        s.events.append(("ah", float(on), float(on + seg)))
    s.add("aspiration", 0.2 * ramp)
    s.hold_max("jaw_open", rng.uniform(0.4, 0.6) * ramp ** 1.5)
    s.hold_max("brow_raise", rng.uniform(0.5, 0.85) * ramp)
    s.hold_max("lid_close", rng.uniform(0.55, 0.8) * ramp)
    s.hold_max("nose_wrinkle", 0.4 * ramp ** 2)
    # The explosion: broadband burst, eyes shut, jaw snaps shut then rounds for the 'choo'.
    bt = env(t, b_on, b_on + burst * 0.5, 0.015, burst * 0.6)
    s.add("frication", rng.uniform(0.8, 1.0) * bt)
    s.hold_max("voicing", 0.3 * bt)
    s.tracks["f0_rel"] = np.where(bt > 1e-3, 1.3, s.tracks["f0_rel"])
    shut = env(t, b_on - 0.04, b_on + burst + tail * 0.5, 0.04, rng.uniform(0.3, 0.6))
    s.hold_max("lid_close", shut)
    s.hold_max("nose_wrinkle", rng.uniform(0.6, 0.9) * shut)
    s.hold_max("upper_lip_raise", rng.uniform(0.3, 0.6) * shut)
    s.hold_max("brow_lower", rng.uniform(0.4, 0.7) * shut)
    s.tracks["brow_raise"] *= 1 - shut
    s.tracks["jaw_open"] *= 1 - env(t, b_on - 0.05, s.duration, 0.06, 0.1)
    s.hold_max("jaw_open", 0.2 * env(t, b_on + 0.02, b_on + burst, 0.03, 0.1))
    s.hold_max("lip_round", rng.uniform(0.3, 0.6) * env(t, b_on, b_on + burst, 0.03, 0.1))
    s.add("aspiration", 0.3 * env(t, b_on + burst, b_on + burst + 0.01, 0.01, tail))
    g = perf.head_gain
    s.add("pitch", -g * rng.uniform(0.04, 0.1) * ramp)
    jerk = env(t, b_on - 0.03, b_on + 0.05, rng.uniform(0.06, 0.1), rng.uniform(0.35, 0.6))
    s.add("pitch", g * rng.uniform(0.17, 0.35) * jerk)
    s.add("tz", g * rng.uniform(12, 28) * jerk)
    s.add("ty", -g * rng.uniform(4, 10) * jerk)
    s.events += [("build", float(pre), float(pre + build)), ("burst", float(b_on), float(b_on + burst))]
    _common(s, perf, rng)
    return s


def yawn(perf: Performer, rng: np.random.Generator) -> Script:
    pre, post = rng.uniform(0.2, 0.4), rng.uniform(0.25, 0.45)
    opening = rng.uniform(1.5, 4.0)
    peak = rng.uniform(0.3, 0.8)
    exhale = rng.uniform(0.8, 1.6)
    close = rng.uniform(0.4, 0.7)
    ex_on = pre + opening + peak
    s = _new(ex_on + exhale + close + post)
    t = s.t
    wide = rng.uniform(0.85, 1.0)
    whole = env(t, pre, ex_on + exhale * 0.6, opening, exhale * 0.4 + close)
    s.hold_max("jaw_open", wide * whole)
    s.hold_max("lip_stretch", rng.uniform(0.3, 0.5) * whole)
    s.hold_max("brow_raise", rng.uniform(0.5, 0.8) * env(t, pre + 0.3 * opening, ex_on + exhale, opening * 0.6, close))
    s.hold_max("lid_close", rng.uniform(0.5, 0.85) * env(t, pre + 0.4 * opening, ex_on + exhale, opening * 0.5, close + 0.2))
    s.hold_max("squint", rng.uniform(0.1, 0.3) * whole)
    s.add("inhale", rng.uniform(0.3, 0.5) * env(t, pre + 0.1, ex_on - 0.1, 0.4, 0.3))
    v = rng.uniform(0.5, 0.75) * env(t, ex_on, ex_on + exhale, 0.1, 0.3)
    s.hold_max("voicing", v)
    frac = np.clip((t - ex_on) / exhale, 0, 1)
    s.tracks["f0_rel"] = np.where(v > 1e-3, rng.uniform(0.85, 0.95) - 0.3 * frac, s.tracks["f0_rel"])
    s.add("aspiration", 0.35 * v)
    s.hold_max("lip_round", rng.uniform(0.2, 0.45) * frac * env(t, ex_on, ex_on + exhale, 0.2, close))
    g = perf.head_gain
    s.add("pitch", -g * rng.uniform(0.08, 0.18) * whole)
    s.add("tz", -g * rng.uniform(3, 8) * whole)
    s.events += [("open", float(pre), float(pre + opening)), ("exhale", float(ex_on), float(ex_on + exhale))]
    _common(s, perf, rng)
    return s


ACTION_SCRIPTS: dict[str, Callable[[Performer, np.random.Generator], Script]] = {
    "laugh": laugh, "cry": cry, "sneeze": sneeze, "yawn": yawn,
}
