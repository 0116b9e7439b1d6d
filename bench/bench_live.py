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
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report, write_outputs  # noqa: E402

from nsa.corpus.make import TakeSpec, generate_take  # noqa: E402
from nsa.app.demo import DEMO_CORPUS  # noqa: E402
from nsa.hmm.train import default_bank  # noqa: E402
from nsa.live.config import LiveConfig  # noqa: E402
from nsa.live.pipeline import LivePipeline, bank_neutral_face  # noqa: E402
from nsa.live.sources import ArraySource  # noqa: E402
from nsa.live.streams import match_events, mixed_stream  # noqa: E402
from nsa.live.timing import FrameClock  # noqa: E402
from nsa.markers import ACTIONS  # noqa: E402
from nsa.hmm.synth import FixedLagSynthesizer  # noqa: E402
from robot.config import load_rig  # noqa: E402
from robot.safety import SafetyGate  # noqa: E402
from robot.simulated import MockBackend  # noqa: E402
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


def lag_accuracy(bank: Any, clips: list[tuple[str, np.ndarray]], lags: Sequence[int],
                 options: Any = None) -> dict[int, float]:
    """RMS marker distance (mm) between fixed-lag and offline synthesis, same model, same clip,
    same synthesis options (default: the paper's)."""
    out = {}
    for lag in lags:
        se, n = 0.0, 0
        for action, x in clips:
            A = bank.audio_features(x)
            name = max((m for m in bank.names if bank.entries[m].action == action), key=lambda m: bank.model(m).score(A))
            offline = bank.synthesizer(name, options).synthesize(A)
            fl = FixedLagSynthesizer(bank.model(name), bank.preprocessor, lag=lag, options=options)
            got = [m for a in A if (m := fl.push(a)) is not None]
            online = np.concatenate([np.asarray(got).reshape(-1, 30, 3), fl.flush()])
            se += float(np.sum((online - offline) ** 2))
            n += offline.size
        out[lag] = float(np.sqrt(se / n) * np.sqrt(3))   # per-marker 3-D distance
    return out


def latency_run(bank: Any, retarget: Any, rig: Any, sig: np.ndarray, config: LiveConfig) -> dict[str, Any]:
    mock = MockBackend(rig)
    gate = SafetyGate(mock, rig)
    pipe = LivePipeline(bank, retarget, gate, config=config)
    pipe.warm_up()
    res = pipe.run(ArraySource(sig, bank.sr, realtime=True, blocksize=256), paced=True)
    lat = res.stats["latency"]
    period_ms = 1e3 / bank.fps
    late = _count_over(pipe.times.hist["arrival_to_command"], period_ms)
    return {"arrival": lat["arrival_to_command"], "frame": lat["frame"], "select": lat["select"],
            "timer": res.stats["timer"], "ring": res.stats["ring"], "events": len(res.events),
            "late_fraction": late / max(res.frames, 1), "frames": res.frames}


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
    every = int(10 * bank.fps)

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
    growth = marks[-1][1] - marks[6][1] if len(marks) > 7 else float("nan")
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


def detector_sweep(folder: Path) -> list[dict[str, Any]]:
    """Events per real clip (each embedded in 1 s of noise either side) for detector settings:
    how often one vocalisation stays one event."""
    from nsa.classify import scan_folder
    from nsa.live.events import EventDetector, detect_events
    from nsa.features import mfcc
    from nsa.io.audio import load_audio

    rng = np.random.default_rng(SEED)
    energies = []
    for clip in scan_folder(folder):
        x = load_audio(clip.path).samples
        sig = rng.normal(0, 1e-3, len(x) + 96000).astype(np.float32)
        sig[48000:48000 + len(x)] += x
        energies.append((clip.source_label, mfcc(sig, 48000, 60)[:, 0]))
    rows = []
    for on, off, hang in ((12, 6, 0.35), (12, 6, 0.7), (12, 6, 1.0), (8, 4, 1.0)):
        counts: dict[str, list[int]] = {}
        for label, e in energies:
            counts.setdefault(label, []).append(len(detect_events(e, EventDetector(on_db=on, off_db=off, hangover_s=hang))))
        row: dict[str, Any] = {"what": "detector on real clips", "on_db": on, "off_db": off, "hangover_s": hang}
        for label, c in counts.items():
            row[f"{label}_one_event"] = float(np.mean(np.array(c) == 1))
        rows.append(row)
    return rows


def demo_wall(fresh: bool) -> dict[str, Any]:
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        if fresh:
            env["NSA_CACHE"] = str(Path(tmp) / "cache")
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "nsa.cli", "-q", "demo", "--out", str(Path(tmp) / "demo")],
                           env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        summary = Path(tmp) / "demo" / "summary.json"
        stages = json.loads(summary.read_text())["timings_s"] if summary.is_file() else {}
    return {"fresh_cache": fresh, "wall_s": wall, "exit": p.returncode, "stages_s": stages,
            "stderr_tail": p.stderr[-300:]}


def to_markdown(obj: dict[str, Any], command: str) -> str:
    m = obj["machine"]
    rows = obj["rows"]
    lat = [r for r in rows if r["what"] == "block->command latency"]
    out = ["# Live path benchmark", "", f"Command: `{command}`", "",
           f"Machine: {m['cores']} cores, Python {m['python']}, {m['when']}; 1-min load average "
           f"{obj.get('loadavg', '?')} at start/end (a shared machine: read timings as upper bounds).", "",
           "## Latency: audio block arrival -> servo command written (real time, mock backend behind the gate)", "",
           "The lag itself is algorithmic (lag / 60 fps) and not included. `rms vs offline` is the RMS 3-D "
           "marker distance between fixed-lag and offline synthesis with the same model on unseen voices "
           "(P09, P10).", "",
           "`late` counts frames whose command came more than one frame period (16.7 ms) after their "
           "audio; `poll overruns` counts loop ticks (every 2.7 ms) that were missed.", "",
           "| method | lag (frames) | lag (ms) | p50 (ms) | p95 (ms) | p99 (ms) | frame compute p95 (ms) | selection p50 (ms, worker) | late frames | poll overruns | rms vs offline (mm) |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in lat:
        out.append(f"| {r.get('method', 'avhmm')} | {r['lag_frames']} | {r['lag_ms']:.0f} | {r['p50_ms']:.2f} | {r['p95_ms']:.2f} | "
                   f"{r['p99_ms']:.2f} | {r['frame_p95_ms']:.2f} | {r['select_p50_ms']:.1f} | "
                   f"{100 * r['late_frames']:.2f} % | {100 * r['poll_overruns']:.2f} % | {r['rms_vs_offline_mm']:.3f} |")
    s = obj["soak"]
    det = s["detection"]
    out += ["", f"## Soak: {s['seconds'] / 60:.0f} min stream through the file source, faster than real time", "",
            "Unseen-voice laughs and sneezes, speech-like babble and silence over a steady noise floor.", "",
            f"- speed: {s['speed_x_realtime']:.1f}x real time ({s['frames']} frames in {s['wall_s']:.1f} s)",
            f"- frames whose compute exceeded the 16.7 ms frame period: {s['over_budget_frames']} "
            f"({100 * s['over_budget_fraction']:.3f} %), of which {s['inline_selection_frames']} carried an "
            "inline model selection (on the worker thread when paced)",
            f"- resident memory after the first minute -> end: growth {s['rss_growth_mb_after_1min']:.1f} MB "
            f"(sampled every 10 s: min {min(v for _, v in s['rss_mb']):.0f} MB, max {max(v for _, v in s['rss_mb']):.0f} MB)",
            f"- ring overflows: {s['ring']['overflows']}; gate clips: {s['gate_clips']}; fault: {s['fault']}",
            f"- false alarms (events overlapping no placed sound): {det['false_alarms']}", "",
            "| sound | placed | detected | one event | onset error median (ms) | max (ms) |",
            "| --- | --- | --- | --- | --- | --- |"]
    for lab, d in det["per_label"].items():
        med = d.get("onset_error_ms_median")
        mx = d.get("onset_error_ms_max")
        out.append(f"| {lab} | {d['placed']} | {d['detected']} | {d['single']} | "
                   f"{'' if med is None else f'{med:.0f}'} | {'' if mx is None else f'{mx:.0f}'} |")
    sweep = [r for r in rows if r["what"] == "detector on real clips"]
    if sweep:
        labels = [k for k in sweep[0] if k.endswith("_one_event")]
        out += ["", "## Detector settings on the real nonverbal clips (fraction of clips that stay one event)", "",
                "| on dB | off dB | hangover (s) | " + " | ".join(k.removesuffix("_one_event") for k in labels) + " |",
                "| --- | --- | --- |" + " --- |" * len(labels)]
        for r in sweep:
            out.append(f"| {r['on_db']} | {r['off_db']} | {r['hangover_s']} | "
                       + " | ".join(f"{r[k]:.2f}" for k in labels) + " |")
    out += ["", "## `nsa demo` wall time", "", "| cache | wall (s) | exit | stages (s) |", "| --- | --- | --- | --- |"]
    for d in obj["demo"]:
        stages = ", ".join(f"{k.removesuffix('_s')} {v:.1f}" for k, v in d.get("stages_s", {}).items())
        out.append(f"| {'empty (first run)' if d['fresh_cache'] else 'warm'} | {d['wall_s']:.1f} | {d['exit']} | {stages} |")
    return "\n".join(out) + "\n"


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="short streams, a minute or so")
    ap.add_argument("--json", help="also write the JSON here (default: out/bench/bench_live.json)")
    ap.add_argument("--fresh-demo", action="store_true", help="also time `nsa demo` with an empty cache")
    ap.add_argument("--md", help="write the tables as Markdown here (e.g. docs/results/live_bench.md)")
    args = ap.parse_args(argv)
    quick = args.quick
    print(f"[seed] bench_live: {SEED}")
    load_start = os.getloadavg()[0]
    rig = load_rig()
    bank = default_bank(performers=DEMO_CORPUS[0], takes=DEMO_CORPUS[1])
    retarget = default_retarget(rig.path, source_neutral=bank_neutral_face(bank))
    rows: list[dict[str, Any]] = []

    acc_clips = _clips(bank.sr, int(bank.fps), ACTIONS, 1)[: 4 if quick else 8]
    acc = lag_accuracy(bank, acc_clips, LAGS)
    stream_clips = _clips(bank.sr, int(bank.fps), ("laugh", "sneeze"), 1 if quick else 2)
    rng = np.random.default_rng(SEED)
    sig, _ = mixed_stream(stream_clips, bank.sr, rng, total_s=8.0 if quick else 20.0, speech_fraction=0.2)
    latency_detail: dict[Any, Any] = {}
    # The sweep runs the paper's avhmm at every lag; the shipped default (config/live.toml: avhmm+
    # at its lag) is measured as a row of its own.
    shipped = LiveConfig.load()
    acc_shipped = lag_accuracy(bank, acc_clips, [shipped.lag], shipped.synth_options())[shipped.lag]
    for method, lag in [("avhmm", lag) for lag in LAGS] + [(f"{shipped.method} (shipped)", shipped.lag)]:
        shipped_row = method.endswith("(shipped)")
        r = latency_run(bank, retarget, rig, sig, shipped if shipped_row else LiveConfig.load(lag=lag, method="avhmm"))
        a = r["arrival"]
        rows.append({"what": "block->command latency", "method": method, "lag_frames": lag, "lag_ms": lag * 1e3 / bank.fps,
                     "p50_ms": a["p50_ms"], "p95_ms": a["p95_ms"], "p99_ms": a["p99_ms"],
                     "frame_p95_ms": r["frame"]["p95_ms"], "select_p50_ms": r["select"]["p50_ms"],
                     "late_frames": r["late_fraction"], "poll_overruns": r["timer"]["overrun_fraction"],
                     "ring_overflows": r["ring"]["overflows"],
                     "rms_vs_offline_mm": acc_shipped if shipped_row else acc[lag]})
        latency_detail[f"{method}@{lag}"] = r

    s = soak(bank, retarget, rig, stream_clips, 60.0 if quick else 600.0)
    det = s["detection"]
    soak_row = {"what": "soak (file source, faster than real time)", "stream_s": s["seconds"],
                "speed_x_realtime": s["speed_x_realtime"], "over_budget_fraction": s["over_budget_fraction"],
                "inline_selection_frames": s["inline_selection_frames"],
                "rss_growth_mb": s["rss_growth_mb_after_1min"],
                "onset_err_median_ms": det["onset_error_ms"]["median"], "onset_err_p95_ms": det["onset_error_ms"]["p95"],
                "false_alarms": det["false_alarms"]}
    rows.append(soak_row)
    from nsa.paths import shared_data_dir

    nonverbal = shared_data_dir() / "nonverbal"
    if nonverbal.is_dir():
        rows += detector_sweep(nonverbal)
    demos = [demo_wall(False)]
    if args.fresh_demo:
        demos.append(demo_wall(True))
    for d in demos:
        rows.append({"what": "nsa demo wall time", "fresh_cache": d["fresh_cache"], "wall_s": d["wall_s"],
                     "exit": d["exit"]})
    extra = {"soak": s, "demo": demos, "lag_accuracy_mm": acc, "latency": latency_detail, "quick": quick,
             "note": "shared 2-core machine; timings are pessimistic",
             "loadavg": f"{load_start:.1f}/{os.getloadavg()[0]:.1f}"}
    obj = report("bench_live", rows, extra)
    write_outputs(obj, "bench_live.py", argv if argv is not None else sys.argv[1:], md=args.md, json_path=args.json,
                  to_markdown=to_markdown)
    return obj


if __name__ == "__main__":
    main()
