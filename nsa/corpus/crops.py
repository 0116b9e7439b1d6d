"""Cut copies of a take: a sound as the live path or a user's clip meets it, not whole (``Crops``).

The default classifier learns from whole world takes: lead room noise, the whole sound, trail
noise. It meets two other conditions:

* **live**, it decides on the onset's prefix at ``first_s`` and revises every ``revise_s`` until
  ``settle_s`` on all it has heard (config/live.toml ``[select]``): it always meets the first
  0.15 s to several seconds of an event (``prefix_cut``);
* **a voice note or a take cut by the recording's ends** starts or ends mid-event (``nsa enroll``
  already warns "cut off by the end of the take"): any window of the take that holds at least
  ``first_s`` of the sound and cuts it at one edge or both (``window_cut``).

A crop is an audio cut of the take (``take_cuts``' spans), run through the front end and the
detector's cut as a whole take is, so the floor tracker and the per-event normalisation see only
the cut clip. Lengths come from the live path's decision times and the event's own length, not
from any measured clip set. Which crops the default classifier learns: docs/results/real_voices.md
"Session 23: Y, round 2".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CROPS_VERSION = 1  # bump whenever take_cuts' draws would change
# config/live.toml [select] (the live path's decision times; tests/nsa/corpus/test_crops.py holds
# them equal to LiveConfig's, which the core may not import).
FIRST_S, REVISE_S, SETTLE_S = 0.15, 0.25, 6.0
MAX_DRAWS = 20  # window draws until one edge cuts the sound (else the last draw)
CROPS_KEY = 0xC809  # the crops' own random streams: a take's other draws never move
KINDS = ("prefix", "window")


@dataclass(frozen=True)
class Crops:
    """How many cut copies of each take: ``prefixes`` live-path prefixes, ``windows`` recording windows."""

    prefixes: int = 0
    windows: int = 0

    def __post_init__(self) -> None:
        if self.prefixes < 0 or self.windows < 0:
            raise ValueError(f"crops: prefixes {self.prefixes} and windows {self.windows} must be >= 0")

    def tag(self) -> str:
        """The cache-key text ("" without crops, so keys without them are what they were)."""
        return f"crops v{CROPS_VERSION} p{self.prefixes} w{self.windows}" if self.prefixes or self.windows else ""


NO_CROPS = Crops()
# The variants pre-registered in /tmp/nsa_coord/Y_crops.md (00:51 UTC); real_voices.md "Session 23: Y, round 2".
CROP_VARIANTS: dict[str, Crops] = {"none": NO_CROPS, "v1": Crops(1, 1), "v2": Crops(0, 1)}


def decision_times(duration_s: float, first_s: float = FIRST_S, revise_s: float = REVISE_S,
                   settle_s: float = SETTLE_S) -> np.ndarray:
    """The live path's decision times (``first_s + k * revise_s``, up to ``settle_s``) shorter than the event."""
    t = first_s + revise_s * np.arange(int(np.floor((settle_s - first_s) / revise_s + 1e-9)) + 1)
    return t[t < duration_s]


def prefix_cut(rng: np.random.Generator, on_s: float, off_s: float) -> tuple[float, float] | None:
    """(0, end) of the take up to a decision time after the onset ``on_s`` (uniform over
    ``decision_times``); None when the sound is no longer than the first decision."""
    t = decision_times(off_s - on_s)
    return None if len(t) == 0 else (0.0, on_s + float(rng.choice(t)))


def window_cut(rng: np.random.Generator, on_s: float, off_s: float, total_s: float,
               first_s: float = FIRST_S) -> tuple[float, float] | None:
    """(start, end) of a recording window over a take of ``total_s`` whose sound lies in
    ``on_s``-``off_s``: start ~ U(0, off - first_s), end ~ U(max(start, on) + first_s, total), so at
    least ``first_s`` of the sound; redrawn (``MAX_DRAWS``) until an edge cuts the sound. None when
    the sound is no longer than ``first_s``."""
    if off_s - on_s <= first_s:
        return None
    for _ in range(MAX_DRAWS):
        r0 = float(rng.uniform(0.0, off_s - first_s))
        r1 = float(rng.uniform(max(r0, on_s) + first_s, total_s))
        if r0 > on_s or r1 < off_s:
            break
    return r0, r1


def take_cuts(crops: Crops, seed: int, index: int, key: int, on_s: float, off_s: float,
              total_s: float) -> list[tuple[str, float, float]]:
    """(kind, start_s, end_s) of ``crops``' cuts of speaker ``index``'s take ``key`` (its action's
    index), each kind and copy on its own stream (so one prefix + one window cuts the same window as
    one window alone)."""
    if not 0.0 <= on_s < off_s <= total_s:
        raise ValueError(f"take cuts: sound {on_s}-{off_s} s must lie in a take of {total_s} s")
    out = []
    for k, (kind, n) in enumerate(zip(KINDS, (crops.prefixes, crops.windows))):
        for copy in range(n):
            rng = np.random.default_rng([seed, index, key, k, copy, CROPS_KEY])
            span = prefix_cut(rng, on_s, off_s) if kind == "prefix" else window_cut(rng, on_s, off_s, total_s)
            if span is not None:
                out.append((kind, *span))
    return out
