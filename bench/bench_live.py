"""Benchmark of the live path: block-to-command latency per fixed-synthesis lag with the accuracy
cost of each lag against offline synthesis, a long soak stream fed faster than real time, and
the wall time of `nsa demo`.

    python bench/bench_live.py [--quick] [--json FILE] [--fresh-demo]

Latency is measured in real time (file source paced like a microphone, mock backend behind
the safety gate): from the moment the audio block completing a frame entered the ring buffer
to the moment that frame's command was written. It excludes the lag itself, which is
algorithmic (lag / 60 fps). Timings are wall-clock on a shared machine: read them as upper
bounds and compare rows of one run as ratios.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report  # noqa: E402

from nsa.corpus.make import TakeSpec, generate_take  # noqa: E402
from nsa.demo import DEMO_CORPUS  # noqa: E402
from nsa.hmm.bank import default_bank  # noqa: E402
from nsa.live.pipeline import FrameClock, LiveConfig, LivePipeline, bank_neutral_face  # noqa: E402
from nsa.live.sources import ArraySource  # noqa: E402
from nsa.live.streams import match_events, mixed_stream  # noqa: E402
from nsa.markers import ACTIONS  # noqa: E402
from nsa.synth import FixedLagSynthesizer  # noqa: E402
from robot.config import load_rig  # noqa: E402
from robot.safety import SafetyGate  # noqa: E402
from robot.testing import MockBackend  # noqa: E402
from sim.rig import default_retarget  # noqa: E402

SEED = 0
LAGS = (0, 3, 6, 10)
UNSEEN = (8, 9)   # P09, P10: voices the bank never heard


def _clips(sr: int, fps: int, actions: Sequence[str], n_takes: int) -> list[tuple[str, np.ndarray]]:
    out = []
    for perf in UNSEEN:
        for a in actions:
            for k in range(n_takes):
                spec = TakeSpec(perf, a, k, SEED, fps, sr, 0.0, 0.0)
                out.append((a, generate_take(spec)[0]))
    return out


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def lag_accuracy(bank: Any, clips: list[tuple[str, np.ndarray]], lags: Sequence[int]) -> dict[int, float]:
    """RMS marker distance (mm) between fixed-lag and offline synthesis, same model, same clip."""
    out = {}
    for lag in lags:
        se, n = 0.0, 0
        for action, x in clips:
            A = bank.audio_features(x)
            name = max((m for m in bank.names if bank.entries[m].action == action), key=lambda m: bank.model(m).score(A))
            offline = bank.synthesizer(name).synthesize(A)
            fl = FixedLagSynthesizer(bank.model(name), bank.preprocessor, lag=lag)
            got = [m for a in A if (m := fl.push(a)) is not None]
            online = np.concatenate([np.asarray(got).reshape(-1, 30, 3), fl.flush()])
            se += float(np.sum((online - offline) ** 2))
            n += offline.size
        out[lag] = float(np.sqrt(se / n) * np.sqrt(3))   # per-marker 3-D distance
    return out


def latency_run(bank: Any, retarget: Any, rig: Any, sig: np.ndarray, lag: int) -> dict[str, Any]:
    mock = MockBackend(rig)
    gate = SafetyGate(mock, rig)
    pipe = LivePipeline(bank, retarget, gate, config=LiveConfig.load(lag=lag))
    pipe.warm_up()
    res = pipe.run(ArraySource(sig, bank.sr, realtime=True, blocksize=256), paced=True)
    lat = res.stats["latency"]
    return {"arrival": lat["arrival_to_command"], "frame": lat["frame"], "select": lat["select"],
            "timer": res.stats["timer"], "ring": res.stats["ring"], "events": len(res.events)}


def soak(bank: Any, retarget: Any, rig: Any, clips: list[tuple[str, np.ndarray]], seconds: float) -> dict[str, Any]:
    rng = np.random.default_rng(SEED)
    sig, placed = mixed_stream(clips, bank.sr, rng, total_s=seconds, speech_fraction=0.3)
    clock = FrameClock(bank.fps)
    mock = MockBackend(rig, clock=clock)
    # The mock keeps every write for tests; a soak must not grow with it.
    mock.writes = _Discard()
    gate = SafetyGate(mock, rig, clock=clock)
    pipe = LivePipeline(bank, retarget, gate, config=LiveConfig.load(), frame_clock=clock)
    pipe.warm_up()
    src = ArraySource(sig, bank.sr)
    marks: list[tuple[float, float]] = []
    orig = pipe.process_frame
    every = int(60 * bank.fps)

    def tracked(a: np.ndarray, arrival: float) -> dict[str, float]:
        if pipe.t % every == 0:
            marks.append((pipe.t / bank.fps, _rss_mb()))
        return orig(a, arrival)

    pipe.process_frame = tracked  # type: ignore[method-assign]
    t0 = time.perf_counter()
    res = pipe.run(src)
    wall = time.perf_counter() - t0
    lat = res.stats["latency"]
    period_ms = 1e3 / bank.fps
    frame_hist = pipe.times.hist["frame"]
    wait_hist = pipe.times.hist["select_wait"]
    over_total = _count_over(frame_hist, period_ms)
    score = match_events(placed, [e["onset_s"] for e in res.events], [e["offset_s"] for e in res.events])
    # Memory after the first minute (caches warm) against the end.
    growth = marks[-1][1] - marks[1][1] if len(marks) > 2 else float("nan")
    return {"seconds": seconds, "wall_s": wall, "speed_x_realtime": seconds / wall, "frames": res.frames,
            "over_budget_frames": over_total, "over_budget_fraction": over_total / max(res.frames, 1),
            "inline_selection_frames": _count_over(wait_hist, period_ms),
            "rss_mb": marks, "rss_growth_mb_after_1min": growth, "detection": score,
            "frame_ms": lat["frame"], "ring": res.stats["ring"],
            "gate_clips": res.stats["gate"]["clips_by_kind"], "fault": res.stats["fault"]}


class _Discard(list):
    def append(self, item: Any) -> None:
        pass


def _count_over(hist: Any, limit_ms: float) -> int:
    edges_ms = hist._edges * 1e3
    counts = hist._counts
    # bin i (1..n) holds values in [edges[i-1], edges[i]); count bins entirely above the limit
    above = np.concatenate([[False], edges_ms[:-1] >= limit_ms, [True]])
    return int(counts[above].sum())


def demo_wall(fresh: bool) -> dict[str, Any]:
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        if fresh:
            env["NSA_CACHE"] = str(Path(tmp) / "cache")
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "nsa.cli", "-q", "demo", "--out", str(Path(tmp) / "demo")],
                           env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    return {"fresh_cache": fresh, "wall_s": wall, "exit": p.returncode, "stderr_tail": p.stderr[-300:]}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="short streams, a minute or so")
    ap.add_argument("--json", help="also write the JSON here (default: out/bench/bench_live.json)")
    ap.add_argument("--fresh-demo", action="store_true", help="also time `nsa demo` with an empty cache")
    args = ap.parse_args(argv)
    quick = args.quick
    print(f"[seed] bench_live: {SEED}")
    rig = load_rig()
    bank = default_bank(performers=DEMO_CORPUS[0], takes=DEMO_CORPUS[1])
    retarget = default_retarget(rig.path, source_neutral=bank_neutral_face(bank))
    rows: list[dict[str, Any]] = []

    acc_clips = _clips(bank.sr, int(bank.fps), ACTIONS, 1)[: 4 if quick else 8]
    acc = lag_accuracy(bank, acc_clips, LAGS)
    stream_clips = _clips(bank.sr, int(bank.fps), ("laugh", "sneeze"), 1 if quick else 2)
    rng = np.random.default_rng(SEED)
    sig, _ = mixed_stream(stream_clips, bank.sr, rng, total_s=8.0 if quick else 20.0, speech_fraction=0.2)
    for lag in LAGS:
        r = latency_run(bank, retarget, rig, sig, lag)
        a = r["arrival"]
        rows.append({"what": "block->command latency", "lag_frames": lag, "lag_ms": lag * 1e3 / bank.fps,
                     "p50_ms": a["p50_ms"], "p95_ms": a["p95_ms"], "p99_ms": a["p99_ms"],
                     "frame_p95_ms": r["frame"]["p95_ms"], "select_p50_ms": r["select"]["p50_ms"],
                     "overruns": r["timer"]["overrun_fraction"], "ring_overflows": r["ring"]["overflows"],
                     "rms_vs_offline_mm": acc[lag]})

    s = soak(bank, retarget, rig, stream_clips, 60.0 if quick else 600.0)
    det = s["detection"]
    soak_row = {"what": "soak (file source, faster than real time)", "stream_s": s["seconds"],
                "speed_x_realtime": s["speed_x_realtime"], "over_budget_fraction": s["over_budget_fraction"],
                "inline_selection_frames": s["inline_selection_frames"],
                "rss_growth_mb": s["rss_growth_mb_after_1min"],
                "onset_err_median_ms": det["onset_error_ms"]["median"], "onset_err_p95_ms": det["onset_error_ms"]["p95"],
                "false_alarms": det["false_alarms"]}
    rows.append(soak_row)
    demos = [demo_wall(False)]
    if args.fresh_demo:
        demos.append(demo_wall(True))
    for d in demos:
        rows.append({"what": "nsa demo wall time", "fresh_cache": d["fresh_cache"], "wall_s": d["wall_s"],
                     "exit": d["exit"]})
    extra = {"soak": s, "demo": demos, "lag_accuracy_mm": acc, "quick": quick,
             "note": "shared 2-core machine; timings are pessimistic"}
    obj = report("bench_live", rows, extra)
    if args.json:
        from nsa.io.atomic import write_text
        import json

        write_text(args.json, json.dumps(obj, indent=2, default=str))
    return obj


if __name__ == "__main__":
    main()
