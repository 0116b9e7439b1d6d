"""``nsa demo``: the whole product on embedded defaults, offline, with no microphone or head.

1. the default model bank (built from the synthetic corpus on first use, then cached);
2. one clip per action from a performer the bank has never heard (an unknown voice);
3. the clips, with silence between them, streamed through the live pipeline: detection,
   classification by the bank's likelihoods, selection, fixed-lag synthesis, retarget,
   safety gate;
4. the servo trajectory the gate sent, played on the MuJoCo rig, rendered to an mp4 with the
   input audio and the detected events (where offscreen GL works), plotted, and summarised in
   summary.json + summary.md.

A core module: the simulator pieces (``play``, ``render``, ``plot_servos``), the retarget and the
gate are passed in by nsa/cli.py.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from nsa.io.atomic import write_text
from nsa.live.config import LiveConfig
from nsa.live.pipeline import LivePipeline
from nsa.live.sources import ArraySource
from nsa.live.streams import Placed, match_events, sound_onset
from nsa.live.timing import FrameClock
from nsa.markers import ACTIONS
from nsa.io.jsonable import finite, json_default

log = logging.getLogger(__name__)

# The demo's bank is the one default bank that replay and live use too (8 performers x 8 takes):
# one first-run build (corpus and 32 models, 35 s on this 2-core machine unloaded, about 110 s
# under heavy load) instead of two different banks. `nsa demo --model BANK` uses another.
DEMO_CORPUS = (8, 8)
DEMO_PERFORMER = 8      # P09: in neither the demo bank (P01..P04) nor the default bank (P01..P08)
DEMO_SEED = 0
GAP_S = 1.5
NOISE_RMS = 1e-3


def demo_clips(sr: int = 48000, fps: int = 60) -> list[tuple[str, np.ndarray]]:
    """One take per action by the unseen performer, from the corpus generator."""
    from nsa.corpus.make import TakeSpec, generate_take

    out = []
    for i, action in enumerate(ACTIONS):
        spec = TakeSpec(perf_index=DEMO_PERFORMER, action=action, take=0, seed=DEMO_SEED, fps=fps,
                        sr=sr, noise_mm=0.0, dropouts=0.0)
        audio, _, _ = generate_take(spec)
        out.append((action, audio))
    return out


def demo_stream(clips: list[tuple[str, np.ndarray]], sr: int, seed: int = 0) -> tuple[np.ndarray, list[Placed]]:
    """The clips in order, separated by ``GAP_S`` of background noise, peak-normalised."""
    rng = np.random.default_rng(seed)
    parts, placed, pos = [rng.normal(0, NOISE_RMS, int(GAP_S * sr))], [], GAP_S
    for label, x in clips:
        x = np.asarray(x, dtype=np.float32) * (0.5 / (np.abs(x).max() + 1e-12))
        parts += [x + rng.normal(0, NOISE_RMS, len(x)), rng.normal(0, NOISE_RMS, int(GAP_S * sr))]
        placed.append(Placed(label, pos + sound_onset(x, sr), pos + len(x) / sr))
        pos += len(x) / sr + GAP_S
    return np.concatenate(parts).astype(np.float32), placed


def run_demo(out: str | Path, bank: Any, retarget: Any, gate: Any, frame_clock: FrameClock | None, *,
             play: Callable[[np.ndarray, float], Any],
             render: Callable[..., dict[str, Any] | None] | None = None,
             plot_servos: Callable[..., Any] | None = None,
             progress: Callable[[str], None] = log.info, timings: dict[str, float] | None = None,
             profile: Any = None, caps: Any = None) -> dict[str, Any]:
    """Run the demo into ``out``; returns the summary (also written as summary.json/.md).
    With a speaker ``profile`` (``nsa demo --profile``), ``bank`` is its bank, and its classifier
    and room thresholds are used as ``nsa live`` uses them. ``caps`` (``nsa.motion.plan.Caps``,
    the gate's servo order): the live path plans its frames within them, as ``nsa live`` does."""
    from nsa.io.audio import save_audio

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    times = dict(timings or {})
    t0 = time.perf_counter()
    progress(f"generating one clip per action by an unseen performer (P{DEMO_PERFORMER + 1:02d})")
    sig, placed = demo_stream(demo_clips(bank.sr, int(bank.fps)), bank.sr)
    save_audio(out / "input.wav", sig, bank.sr)
    times["clips_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    progress(f"streaming {len(sig) / bank.sr:.1f} s through the live pipeline "
             "(detect -> classify -> select -> fixed-lag synthesis -> retarget -> safety gate)")
    cfg = LiveConfig.load(idle=True)
    if profile is not None:
        cfg = dataclasses.replace(cfg, detect=profile.detector_settings(cfg.detect))
    pipe = LivePipeline(bank, retarget, gate, config=cfg, frame_clock=frame_clock,
                        classifier=None if profile is None else profile.classifier, caps=caps)
    pipe.warm_up()
    result = pipe.run(ArraySource(sig, bank.sr), record=out / "session", stats_path=out / "live_stats.json")
    q_sent = pipe.recorded_servos()
    times["pipeline_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    progress(f"playing {len(q_sent)} frames on the MuJoCo rig")
    report = play(q_sent, bank.fps)
    times["sim_s"] = time.perf_counter() - t0
    files: dict[str, Any] = {"input": str(out / "input.wav"), "session": str(out / "session"),
                             "live_stats": str(out / "live_stats.json")}
    t0 = time.perf_counter()
    if render is not None:
        progress("rendering the video")
        # the input audio (muxed in sync) and the events (overlaid) go with the pictures
        rendered = render(report, out / "demo.mp4", audio=(sig, bank.sr), events=result.events)
        if rendered is not None:
            files["video"] = rendered.get("path")
            files["contact_sheet"] = rendered.get("sheet")
    times["render_s"] = time.perf_counter() - t0
    if plot_servos is not None:
        files["servo_plot"] = str(plot_servos(report, out / "servos.png", events=result.events))
    files["events_plot"] = str(plot_events(sig, bank, placed, result.events, out / "events.png"))

    score = match_events(placed, [e["onset_s"] for e in result.events], [e["offset_s"] for e in result.events])
    clips = []
    for p in placed:
        hits = [e for e in result.events if e["onset_s"] < p.end_s and (e["offset_s"] or 1e9) > p.start_s]
        e = hits[0] if hits else None
        clips.append({"action": p.label, "start_s": p.start_s,
                      "detected": e is not None, "events": len(hits),
                      "onset_error_ms": None if e is None else (e["onset_s"] - p.start_s) * 1e3,
                      "classified": None if e is None else e["action"],
                      "model": None if e is None else e["model"],
                      "confidence": None if e is None else e["confidence"],
                      "correct": e is not None and e["action"] == p.label})
    lat = result.stats["latency"]["arrival_to_command"]
    summary = {"clips": clips, "accuracy": float(np.mean([c["correct"] for c in clips])),
               "detection": score, "stop_reason": result.stop_reason, "frames": result.frames,
               "latency_ms": {k: lat[k] for k in ("p50_ms", "p95_ms", "p99_ms", "max_ms")},
               "lag_ms": result.stats["lag_ms"], "gate": result.stats.get("gate"),
               "playback": report.to_json() if hasattr(report, "to_json") else None,
               "bank": {"models": len(bank), "mode": bank.mode}, "files": files, "timings_s": times,
               "profile": None if profile is None else str(profile.path)}
    write_text(out / "summary.json", json.dumps(finite(summary), indent=2, default=json_default, allow_nan=False))
    write_text(out / "summary.md", summary_markdown(summary))
    return summary


def plot_events(sig: np.ndarray, bank: Any, placed: list[Placed], events: list[dict[str, Any]],
                path: Path) -> Path:
    """Energy envelope with the true clips (shaded) and the detected, classified events."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from nsa.io.atomic import atomic_path

    e = bank.audio_features(sig)[:, 0] * 10 / np.log(10)
    t = np.arange(len(e)) / bank.fps
    fig, ax = plt.subplots(figsize=(10, 3))
    ax.plot(t, e, lw=0.7, color="0.3")
    for p in placed:
        ax.axvspan(p.start_s, p.end_s, color="tab:green", alpha=0.15)
        ax.text(p.start_s, e.max() + 2, p.label, fontsize=8, color="tab:green")
    for ev in events:
        off = ev["offset_s"] if ev["offset_s"] is not None else t[-1]
        ax.plot([ev["onset_s"], off], [e.min() - 2] * 2, lw=4, color="tab:orange")
        ax.text(ev["onset_s"], e.min() - 8, f"{ev['action']} ({ev['confidence']:.2f})", fontsize=7,
                color="tab:orange")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("frame energy (dB)")
    ax.set_title("true clips (green) and detected events with their action (orange)", fontsize=9)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path


def summary_markdown(s: dict[str, Any]) -> str:
    lines = ["# nsa demo", "",
             f"Unknown voice (performer P{DEMO_PERFORMER + 1:02d}, not in the bank of {s['bank']['models']} "
             f"models), one clip per action, streamed through the live pipeline.", "",
             "| clip | detected | onset error (ms) | classified | model | confidence |",
             "| --- | --- | --- | --- | --- | --- |"]
    for c in s["clips"]:
        err = "" if c["onset_error_ms"] is None else f"{c['onset_error_ms']:.0f}"
        conf = "" if c["confidence"] is None else f"{c['confidence']:.2f}"
        lines.append(f"| {c['action']} | {'yes' if c['detected'] else 'no'} ({c['events']} event(s)) | {err} "
                     f"| {c['classified'] or ''} | {c['model'] or ''} | {conf} |")
    lat = s["latency_ms"]
    lines += ["", f"- action accuracy: {s['accuracy']:.2f}",
              f"- block-to-command latency: p50 {lat['p50_ms']:.2f} ms, p95 {lat['p95_ms']:.2f} ms "
              f"(plus the synthesis lag of {s['lag_ms']:.0f} ms)",
              f"- stop: {s['stop_reason']}, {s['frames']} frames",
              "- timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in s["timings_s"].items()),
              "- files: " + ", ".join(f"{k}: `{v}`" for k, v in s["files"].items() if v)]
    return "\n".join(lines) + "\n"
