"""Synthetic performers: who they are (face proportions, voice, habits), drawn from ranges.

Every trait varies within a realistic range and overlaps across performers of the same sex, so
no single constant tells performers (or sexes, apart from the voice's natural f0/tract ranges)
apart. The ranges are listed in docs/CORPUS.md.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from nsa.corpus.face import AU_NAMES


@dataclass(frozen=True)
class Performer:
    pid: str
    sex: str                 # "F" or "M"
    f0: float                # modal f0, Hz
    vtl_cm: float            # vocal-tract length; formants scale by 17 / vtl_cm
    jitter: float            # cycle-to-cycle f0 sd (fraction)
    shimmer: float           # cycle-to-cycle amplitude sd (fraction)
    breathiness: float       # aspiration mixed into voicing (0..1)
    loudness: float          # output gain (mic distance, vocal effort)
    lag_s: float             # how far the face leads the voice
    head_scale: float        # overall head size
    dims: tuple[float, float, float]   # width, height, depth multipliers
    au_gain: tuple[float, ...]          # expressivity per action unit (AU_NAMES order)
    laugh_rate: float        # laugh bursts per second
    head_gain: float         # how much the head moves with an action
    blink_rate: float        # spontaneous blinks per second
    shape_seed: int          # seeds the per-marker face shape and AU direction details

    def to_dict(self) -> dict:
        return asdict(self)


def sample_performer(index: int, seed: int) -> Performer:
    """Performer ``index`` (0-based) of corpus ``seed``: even indices female, odd male.

    Seeded by (seed, index) alone, so a smaller corpus is a prefix of a larger one.
    """
    rng = np.random.default_rng([seed, index, 0x5EED])
    female = index % 2 == 0
    return Performer(
        pid=f"P{index + 1:02d}",
        sex="F" if female else "M",
        f0=float(rng.uniform(185, 245) if female else rng.uniform(95, 140)),
        vtl_cm=float(rng.uniform(13.8, 15.4) if female else rng.uniform(16.0, 18.0)),
        jitter=float(rng.uniform(0.005, 0.02)),
        shimmer=float(rng.uniform(0.02, 0.08)),
        breathiness=float(rng.uniform(0.05, 0.3) + (0.05 if female else 0.0)),
        loudness=float(rng.uniform(0.5, 1.0)),
        lag_s=float(rng.uniform(0.03, 0.08)),
        head_scale=float(rng.uniform(0.90, 0.99) if female else rng.uniform(0.97, 1.07)),
        dims=tuple(float(v) for v in rng.normal(1.0, 0.04, 3)),
        au_gain=tuple(float(v) for v in rng.uniform(0.7, 1.3, len(AU_NAMES))),
        laugh_rate=float(rng.uniform(4.0, 5.0)),
        head_gain=float(rng.uniform(0.6, 1.4)),
        blink_rate=float(rng.uniform(0.15, 0.4)),
        shape_seed=int(rng.integers(0, 2**31 - 1)),
    )
