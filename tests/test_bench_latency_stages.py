"""bench_latency's split of an onset's bus latency into decided (the content run) and delivered
(the rest), session 30's low on bd187b6: a join of two runs by the sound's audible onset, with no
test. What it must do: join rows of the same sound (its onset rounded to the microsecond), leave
out a sound one run lacks or did not move, and split bus = decided + delivered."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path
from types import ModuleType

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


def _bench_latency(monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    monkeypatch.syspath_prepend(str(BENCH))
    spec = importlib.util.spec_from_file_location("nsa_test_bench_latency", BENCH / "bench_latency.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_stages_join_the_same_sound_and_skip_what_one_run_lacks(monkeypatch: pytest.MonkeyPatch) -> None:
    split = _bench_latency(monkeypatch).split_stages
    onsets = [{"audible_onset_s": 1.2500004, "label": "laugh", "ms_0.02": 90.0},   # 1.25 in both, float noise
              {"audible_onset_s": 3.0, "label": "cry", "ms_0.02": 120.0},          # the content run moved it too
              {"audible_onset_s": 5.0, "label": "yawn", "ms_0.02": 80.0},          # not in the content run
              {"audible_onset_s": 7.0, "label": "sneeze", "ms_0.02": None}]        # the bus run never moved it
    content = {"rows": [{"audible_onset_s": 1.25, "ms": 60.0, "frame": 80},
                        {"audible_onset_s": 3.0, "ms": 100.0, "frame": 190},
                        {"audible_onset_s": 7.0, "ms": 40.0, "frame": 430},
                        {"label": "no onset key", "ms": 1.0}]}
    out = split(onsets, content)
    assert out["n"] == 2
    assert [(r["label"], r["decided_ms"], r["delivered_ms"]) for r in out["rows"]] == \
        [("laugh", 60.0, 30.0), ("cry", 100.0, 20.0)]
    assert all(math.isclose(r["bus_ms"], r["decided_ms"] + r["delivered_ms"]) for r in out["rows"])
    assert out["decided_p50"] == 80.0 and out["delivered_mean"] == 25.0


def test_no_joined_sound_gives_empty_stages(monkeypatch: pytest.MonkeyPatch) -> None:
    out = _bench_latency(monkeypatch).split_stages([{"audible_onset_s": 2.0, "label": "laugh", "ms_0.02": 50.0}],
                                                   {"rows": [{"audible_onset_s": 2.1, "ms": 10.0}]})
    assert out["n"] == 0 and out["rows"] == [] and math.isnan(out["delivered_p50"])
