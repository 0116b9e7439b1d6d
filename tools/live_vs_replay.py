"""Where ``nsa live`` decides differently from ``nsa replay`` on the same clip (issue 9; session 24, C).

On ``../shared/data/nonverbal`` live's frame-weighted action is right for 48.75 % of the clips and
replay's for 56.25 % (docs/results/real_voices.md). This describes the gap on SYNTHETIC held-out
clips only (voice world speakers ``--first`` on, one take per action; no real data): per clip,
replay's action (``tools/real_voices.py``'s ``choose_events``: the first animated event, classified
whole) against live's (``tools/live_real_voices.py``'s ``LiveRun``: the shipped pipeline on an
``ArraySource``, its decisions at 0.15 / 0.4 / 0.65 / 0.9 s and at ``settle_s``, its last decision,
and the action shown for most of the event's frames), and for each clip where live's frame-weighted
action differs from replay's, why:

* ``early``: live's last decision equals replay's, but the earlier (onset-prefix) decisions were
  shown for most of the event's frames;
* ``never``: no live decision equals replay's (the prefixes up to ``settle_s`` are all classified
  otherwise than the whole event);
* ``late``: a decision equal to replay's came but a later revision left it;
* ``segmentation``: live's first event is not replay's (another event count or first-event span,
  more than 3 frames apart): a different piece of audio was classified;
* ``confidence``: live showed nothing (below ``min_confidence``) where replay animated.

    .venv/bin/python tools/live_vs_replay.py [--speakers 15] [--first 300]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))


def replay_events(bank: Any, samples: np.ndarray, classifier: Any, detect: dict) -> list[dict[str, Any]]:
    """Replay's events of a clip: span (frames) and the action it animates ("none": not animated)."""
    from nsa.live.choose import choose_model
    from nsa.live.events import EventDetector, clip_events

    A = bank.audio_features(samples)
    out = []
    fps = float(bank.fps)
    for ev in clip_events(samples, bank.sr, fps, A, bank.features, EventDetector(fps=fps, **detect)):
        choice = choose_model(bank, A[ev.onset:ev.offset], classifier, 0.0)
        animated = choice.model is not None and choice.action not in ("other", "unknown")
        out.append({"onset": int(ev.onset), "offset": int(ev.offset), "action": choice.action if animated else "none",
                    "confidence": float(choice.confidence)})
    return out


def why(rep: list[dict[str, Any]], live: dict[str, Any], fps: float) -> str | None:
    """Why live's frame-weighted action differs from replay's first animated one (None: it does not)."""
    r = next((e["action"] for e in rep if e["action"] != "none"), "none")
    if live["weighted"] == r:
        return None
    ev = live["first_event"]
    first = rep[0] if rep else None
    if ev is None or first is None or len(rep) != live["events"] or \
            abs(int(round(ev["onset_s"] * fps)) - first["onset"]) > 3 or \
            (ev["offset_s"] is not None and abs(int(round(ev["offset_s"] * fps)) - first["offset"]) > 3):
        return "segmentation"
    shown = live["decisions"]
    if live["weighted"] == "none" and r != "none" and all(s == "none" for s in shown):
        return "confidence"
    if shown and shown[-1] == r:
        return "early"
    if r in shown:
        return "late"
    return "never"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speakers", type=int, default=15)
    ap.add_argument("--first", type=int, default=300, help="first world speaker index (>= 300: held out)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "live_vs_replay.json"))
    args = ap.parse_args(argv)
    if args.first < 300:
        raise SystemExit("--first must be >= 300 (held-out world speakers only)")
    from live_real_voices import LiveRun, _shown

    from nsa.cli import _live_retarget
    from nsa.corpus.voice_world import WORLD_VERSION, world_take
    from nsa.hmm.bank_classifier import bank_actions, default_classifier
    from nsa.hmm.train import default_bank
    from nsa.hmm.world_bank import world_adapted
    from nsa.io.atomic import write_text
    from nsa.live.config import LiveConfig
    from nsa.parallel import bound_thread_pools
    from robot.config import load_rig

    bound_thread_pools()
    t0, load0 = time.perf_counter(), os.getloadavg()
    corpus_bank = default_bank()
    clf = default_classifier(corpus_bank)
    bank = world_adapted(corpus_bank)
    rig, cfg = load_rig(), LiveConfig.load()
    detect = dict(cfg.detect)

    class Run(LiveRun):
        def summarise(self, events: list[dict[str, Any]], q: np.ndarray, fps: float) -> dict[str, Any]:
            out = super().summarise(events, q, fps)
            out["first_event"] = {k: events[0][k] for k in ("onset_s", "offset_s")} if events else None
            out["decisions"] = [_shown(c, self.cfg.min_confidence) for c in events[0]["choices"]] if events else []
            return out

    run = Run(bank, clf, rig, _live_retarget(bank, rig), cfg)
    rows = []
    for i in range(args.first, args.first + args.speakers):
        for a in bank_actions(corpus_bank):
            audio, _ = world_take(i, a, 1, 0, bank.sr)
            rep = replay_events(corpus_bank, audio, clf, detect)
            live = run.clip(audio)
            r = next((e["action"] for e in rep if e["action"] != "none"), "none")
            rows.append({"speaker": i, "label": a, "replay": r, "replay_events": len(rep), "live_events": live["events"],
                         "live_at": live["at"], "live_weighted": live["weighted"],
                         "live_last": live["decisions"][-1] if live["decisions"] else "none",
                         "live_decisions": live["decisions"], "why": why(rep, live, bank.fps)})
            print(json.dumps(rows[-1]), flush=True)
    n = len(rows)

    def acc(key: str) -> float:
        return float(np.mean([r[key] == r["label"] for r in rows]))

    keys = list(rows[0]["live_at"]) if rows else []
    res: dict[str, Any] = {
        "data": f"voice world v{WORLD_VERSION} seed 0, speakers {args.first + 1}-{args.first + args.speakers}, "
                f"one take per action (held out: the default classifier trains on speakers 1-120)",
        "machine": f"{platform.machine()} {os.cpu_count()} cores, shared", "clips": n,
        "accuracy": {"replay": acc("replay"), "live_weighted": acc("live_weighted"), "live_last": acc("live_last"),
                     **{f"live_at_{k}": float(np.mean([r["live_at"][k] == r["label"] for r in rows])) for k in keys}},
        "agreement_with_replay": {
            "live_weighted": float(np.mean([r["live_weighted"] == r["replay"] for r in rows])),
            "live_last": float(np.mean([r["live_last"] == r["replay"] for r in rows])),
            **{f"live_at_{k}": float(np.mean([r["live_at"][k] == r["replay"] for r in rows])) for k in keys}},
        "differs_because": dict(Counter(r["why"] for r in rows if r["why"] is not None)),
        "differs_and_replay_right": dict(Counter(r["why"] for r in rows if r["why"] and r["replay"] == r["label"])),
        "differs_and_live_right": dict(Counter(r["why"] for r in rows if r["why"] and r["live_weighted"] == r["label"])),
        "decisions_per_event": float(np.mean([len(r["live_decisions"]) for r in rows])),
        "events": {"replay": dict(Counter(r["replay_events"] for r in rows)),
                   "live": dict(Counter(r["live_events"] for r in rows))},
        "rows": rows,
    }
    res["seconds"] = time.perf_counter() - t0
    res["load_average"] = [load0[0], os.getloadavg()[0]]
    write_text(Path(args.out), json.dumps(res, indent=1, sort_keys=True) + "\n")
    print(json.dumps({k: v for k, v in res.items() if k != "rows"}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
