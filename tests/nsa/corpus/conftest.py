"""The voice worlds' tests measure their takes as the diagnosis did (tools/spectral_dynamics.py)."""

from __future__ import annotations

import runpy
from collections.abc import Callable, Iterable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest


@pytest.fixture(scope="module")
def sd() -> Any:
    """tools/spectral_dynamics.py's functions (the CPP and lag measures the diagnosis used)."""
    path = Path(__file__).resolve().parents[3] / "tools" / "spectral_dynamics.py"
    return SimpleNamespace(**runpy.run_path(str(path)))


@pytest.fixture(scope="module")
def voiced_cpp(sd: Any) -> Callable[..., dict[int, list[np.ndarray]]]:
    """``f(versions, speakers, actions, seed)``: per world version, the cepstral peak prominence
    (Hillenbrand & Houde 1996; ``spectral_dynamics.pair_table``) of the voiced pairs of each take 1
    of those speakers and actions, with its recording channel."""
    from nsa.classify import default_features
    from nsa.corpus.voice_world import world_take

    def measure(versions: Iterable[int], speakers: Iterable[int], actions: Iterable[str],
                seed: int) -> dict[int, list[np.ndarray]]:
        cpp: dict[int, list[np.ndarray]] = {v: [] for v in versions}
        for i in speakers:
            for action in actions:
                for v in cpp:
                    x = world_take(i, action, 1, seed, sd.SR, version=v)[0].astype(float)
                    t = sd.pair_table(x, sd.SR, default_features())
                    cpp[v].append(t["cpp"][t["voiced"]])
        return cpp

    return measure
