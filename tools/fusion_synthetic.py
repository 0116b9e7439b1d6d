"""A synthetic analogue of the fusion-after-``nsa adapt`` protocol (issue 9: "fused with the
classifier >= classifier alone + 3 points"), where a fusion method is chosen before anything is
measured on ``../shared/data/nonverbal`` (docs/results/fusion_synthetic.md).

What it reproduces of the real set: in ``nonverbal`` 42 of 45 speakers have clips of one action
only, so adapting an action's models to its clips teaches them those speakers' voices and
microphones. Here: voice-world speakers ``--first`` on (300+: the shipped default classifier
learns 0-119 of seed 0), speaker ``i`` saying only ``ACTIONS[(i // 2) % 4]`` (so that
the folds' alternation of sorted speakers gives each fold every action), ``--takes`` takes each,
every take of a speaker through that speaker's own recording channel (drawn once per speaker
from the world's channel ranges: the voice and the microphone go with the action), each cut to
its event. The protocol is ``nsa.research.adapted_fusion.adapted_fusion`` unchanged: two
speaker-disjoint folds, the default bank MAP-adapted to one and a classifier trained on it, both
scoring the other, every fusion learnt on inner speaker-disjoint folds of the adaptation fold.

    .venv/bin/python tools/fusion_synthetic.py [--seeds 0 1 2] [--speakers 40] [--takes 2] [--methods ...]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

OUT = ROOT / "docs" / "results" / "fusion_synthetic"
CHANNEL_KEY = 0x5EA7  # the speaker's channel's random stream, apart from the takes'


def _speaker_take(index: int, action: str, take: int, seed: int, sr: int, fps: float, features: Any) -> np.ndarray:
    """Event frames of speaker ``index``'s ``take`` of ``action`` through the speaker's channel."""
    from nsa.corpus.channel import apply_channel, draw_channel
    from nsa.corpus.voice_world import WORLD_CHANNEL_RANGES, WORLD_SR, _at_rate, world_take
    from nsa.hmm.bank_classifier import event_span
    from nsa.hmm.takes import audio_features
    from nsa.io.audio import resample

    dry, _ = world_take(index, action, take, seed, WORLD_SR, channel=False)
    ch = _at_rate(draw_channel(np.random.default_rng([seed, index, CHANNEL_KEY]), WORLD_CHANNEL_RANGES), WORLD_SR)
    wet = apply_channel(dry, WORLD_SR, ch, np.random.default_rng([seed, index, CHANNEL_KEY, take]))
    return event_span(audio_features(resample(wet, WORLD_SR, sr), sr, fps, features)).astype(float)


def one_action_world(bank: Any, seed: int, speakers: int, takes: int, first: int) -> Any:
    """The analogue's clips as a ``LabelledSet``: speaker ``first + i`` has only ``ACTIONS[(i // 2) % 4]``."""
    from nsa.markers import ACTIONS
    from nsa.research.classifier_cv import LabelledSet

    X, y, g = [], [], []
    for i in range(speakers):
        action = ACTIONS[(i // 2) % len(ACTIONS)]
        for t in range(1, takes + 1):
            A = _speaker_take(first + i, action, t, seed, bank.sr, bank.fps, bank.features)
            if len(A) >= 3:
                X.append(A)
                y.append(action)
                g.append(f"W{first + i + 1:03d}")
    ya = np.array(y)
    return LabelledSet(X, ya, ya.copy(), np.array(g))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--speakers", type=int, default=40)
    ap.add_argument("--takes", type=int, default=2)
    ap.add_argument("--first", type=int, default=300)
    ap.add_argument("--normalise", nargs="+", default=["none", "mean"])
    ap.add_argument("--methods", nargs="+", default=None,
                    help="adapted_fusion's methods for every normalisation (default: session 20's per-normalisation set)")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    from nsa.hmm.train import default_bank
    from nsa.io.atomic import write_text
    from nsa.parallel import bound_thread_pools
    from nsa.research.adapted_fusion import METHODS, adapted_fusion

    bound_thread_pools()
    t0 = time.time()
    bank = default_bank()
    runs: dict[str, dict[str, Any]] = {}
    for seed in args.seeds:
        data = one_action_world(bank, seed, args.speakers, args.takes, args.first)
        for how in args.normalise:
            methods = args.methods or {"none": ("stacked", "block_default"), "bias": ("stacked",)}.get(
                how, ("stacked", "block_default", "block_adapted"))
            af = adapted_fusion(bank, data, normalise=how, methods=methods)
            runs[f"{seed}/{how}"] = af
            print(f"seed {seed} normalise {how}: " + ", ".join(
                f"{k} {v:.3f}" for k, v in af.items() if isinstance(v, float)), flush=True)
    report = {"machine": f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
              "load": " ".join(f"{x:.1f}" for x in os.getloadavg()), "command": " ".join(sys.argv),
              "seeds": args.seeds, "speakers": f"{args.first}-{args.first + args.speakers - 1}",
              "takes": args.takes, "methods": list(METHODS), "runs": runs, "wall_s": time.time() - t0}
    report["table"] = table(runs, args.seeds)
    out = Path(args.out)
    write_text(out.with_suffix(".json"), json.dumps(report, indent=1, default=float))
    write_text(out.with_suffix(".md"), markdown(report) + "\n")
    print(markdown(report))
    return 0


def table(runs: dict[str, dict[str, Any]], seeds: list[int]) -> dict[str, dict[str, float]]:
    """Variant -> {seed: mean accuracy over the two folds, "mean": over seeds, "gain": mean - classifier's}."""
    out: dict[str, dict[str, float]] = {}
    for key, af in runs.items():
        seed, how = key.split("/")
        for k, v in af.items():
            if not isinstance(v, float) or k == "seed":
                continue
            name = k if k in ("classifier", "block_default_l2_1", "block_default_l2_10") else f"{k} [{how}]"
            out.setdefault(name, {})[seed] = v
    for name, row in out.items():
        row["mean"] = float(np.mean([row[str(s)] for s in seeds]))
    base = out["classifier"]["mean"]
    for row in out.values():
        row["gain"] = row["mean"] - base
    return out


def markdown(report: dict[str, Any]) -> str:
    seeds = report["seeds"]
    rows = ["# Fusion after `nsa adapt` on a synthetic analogue (issue 9)", "",
            f"`{report['command']}`. Machine: {report['machine']}, load average at the end {report['load']}, "
            f"{report['wall_s']:.0f} s (shared with other engineers' runs). No real data is read.", "",
            f"Voice-world speakers {report['speakers']} of each world seed, each with ONE action (speaker i: "
            f"ACTIONS[(i // 2) % 4], so each fold has every action) and {report['takes']} takes through that speaker's own channel, cut to their event; "
            "the protocol of `nsa.research.adapted_fusion` unchanged (two speaker-disjoint folds; the default bank "
            "MAP-adapted to one, a classifier trained on it, both scoring the other; every fusion learnt on 3 "
            "inner speaker-disjoint folds of the adaptation fold). Accuracy is the mean of the two folds; "
            "[none] / [mean]: the bank's speaker normalisation.", "",
            "| variant | " + " | ".join(f"seed {s}" for s in seeds) + " | mean | gain over the classifier |",
            "| --- |" + " --- |" * (len(seeds) + 2)]
    for name, row in report["table"].items():
        rows.append(f"| {name} | " + " | ".join(f"{row[str(s)]:.3f}" for s in seeds)
                    + f" | {row['mean']:.3f} | {100 * row['gain']:+.1f} |")
    return "\n".join(rows)


if __name__ == "__main__":
    raise SystemExit(main())
