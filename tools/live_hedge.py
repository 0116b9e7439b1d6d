"""The live hedge (config/live.toml ``[select] hedge_confidence``), pre-registered in
/tmp/nsa_coord/L_hedge.md (session 25, L; docs/results/live_real_voices.md "Session 25: L").

``dev``: the hedge's one tuned number, on a DEV set only (voice world speakers 201-240, one take
per action; disjoint from the measurement speakers 301-315, never learnt by the classifier): the
shipped decision (``choose_model``, default classifier, world-adapted bank, as live) on each
clip's first event cut at live's decision lengths below ``hedge_max_s`` and on the whole event;
``hedge_confidence`` = the smallest of ``TAUS`` at which the prefix decisions that confident are
right at least as often as the whole-event decisions (else the largest).

``measure``: the shipped live path (V0) and the hedge (V1) on the same clips, in one run:
* labels on the synthetic held-out speakers 301-315 (``tools/live_vs_replay.py``'s clips): a
  hedged frame is its own category ``hedge``, never right, so hedging cannot win by abstaining;
  frame-weighted (plurality) accuracy, per-decision-time accuracy, frame accuracy, committed-frame
  accuracy and coverage;
* motion on the corpus performers P09-P16 (in no bank; take 0, the default corpus's channel)
  against their true markers: the live output in the bank's marker space (the pipeline's
  cross-faded channel frames), skull-aligned, against the aligned truth plus the performer's
  identity shift, per-marker RMS (mm) over live's first event, at the same frame (what a viewer
  sees) and content-aligned (truth ``lag`` frames earlier); replay's synthesis as the ceiling;
* first motion (onset -> a mouth/brow servo 0.02 rad, frames) on both sets.

    .venv/bin/python tools/live_hedge.py dev
    .venv/bin/python tools/live_hedge.py measure     # V1 = the dev rule's numbers
"""

from __future__ import annotations

import argparse
import dataclasses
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

TAUS = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99)
DEV_FIRST, DEV_N = 200, 40            # world speakers 201-240
TEST_FIRST, TEST_N = 300, 15          # world speakers 301-315 (tools/live_vs_replay.py)
PERFORMERS = tuple(range(8, 16))      # corpus performers P09-P16, in no bank
HEDGE_MAX_S = 1.0
OUT = ROOT / "docs" / "results" / "live_hedge.json"


def _merge(key: str, value: Any) -> None:
    from nsa.io.atomic import write_text

    doc = json.loads(OUT.read_text()) if OUT.is_file() else {}
    doc[key] = value
    write_text(OUT, json.dumps(doc, indent=1, sort_keys=True) + "\n")


def dev(args: argparse.Namespace) -> int:
    from nsa.corpus.voice_world import WORLD_VERSION, world_take
    from nsa.hmm.bank_classifier import bank_actions, default_classifier
    from nsa.hmm.train import default_bank
    from nsa.hmm.world_bank import world_adapted
    from nsa.live.choose import choose_model
    from nsa.live.config import LiveConfig
    from nsa.live.events import EventDetector, detect_events
    from nsa.parallel import bound_thread_pools

    bound_thread_pools()
    t0, load0 = time.perf_counter(), os.getloadavg()
    corpus_bank = default_bank()
    clf = default_classifier(corpus_bank)
    bank = world_adapted(corpus_bank)
    cfg = LiveConfig.load()
    fps = float(bank.fps)
    first = max(3, int(round(cfg.first_s * fps)))
    rev = max(1, int(round(cfg.revise_s * fps)))
    prov = min(first, max(3, int(round(cfg.provisional_s * fps))))  # the provisional choice's frames
    lengths = [prov] + [n for n in range(first, int(round(HEDGE_MAX_S * fps)), rev)]
    acts = list(bank_actions(corpus_bank))
    rows = []
    for i in range(DEV_FIRST, DEV_FIRST + DEV_N):
        for a in bank_actions(corpus_bank):
            audio, _ = world_take(i, a, 1, 0, bank.sr)
            A = bank.audio_features(audio)
            evs = detect_events(A[:, 0], EventDetector(fps=fps, **dict(cfg.detect)))
            if not evs:
                rows.append({"label": a, "whole": None, "prefixes": []})
                continue
            E = A[evs[0].onset:evs[0].offset]
            whole = choose_model(bank, E, clf, cfg.bank_weight)
            pre = [choose_model(bank, E[:n], clf, cfg.bank_weight) for n in lengths if n < len(E)]
            rows.append({"label": a, "whole": [whole.action, whole.confidence],
                         "prefixes": [[c.action, c.confidence, [c.probs.get(b, 0.0) for b in acts]] for c in pre]})
    whole_acc = float(np.mean([r["whole"] is not None and r["whole"][0] == r["label"] for r in rows]))
    table = {}
    for tau in TAUS:
        got = [p[0] == r["label"] for r in rows for p in r["prefixes"] if p[1] >= tau]
        n_all = sum(len(r["prefixes"]) for r in rows)
        table[f"{tau:g}"] = {"precision": float(np.mean(got)) if got else None, "committed": len(got),
                             "of": n_all}
    ok = [tau for tau in TAUS if table[f"{tau:g}"]["precision"] is not None
          and table[f"{tau:g}"]["precision"] >= whole_acc]
    # (amendment A1: no threshold reliable -> every decision on < hedge_max_s hedges: 1.0)
    tau = min(ok) if ok else 1.0
    temp = fit_temperature([p[2] for r in rows for p in r["prefixes"]],
                           [acts.index(r["label"]) for r in rows for _ in r["prefixes"]])
    res = {"data": f"voice world v{WORLD_VERSION} seed 0, speakers {DEV_FIRST + 1}-{DEV_FIRST + DEV_N}, "
                   "one take per action (dev: not the measurement speakers)",
           "prefix_frames": lengths, "whole_event_accuracy": whole_acc, "by_tau": table, "chosen_tau": tau,
           "rule": "smallest tau whose prefix decisions (confidence >= tau) are right at least as often "
                   "as the whole-event decisions; else 1.0 (every decision on < hedge_max_s hedges)",
           "hedge_temperature": temp, "actions": acts,
           "rows": rows, "seconds": time.perf_counter() - t0, "load_average": [load0[0], os.getloadavg()[0]]}
    _merge("dev", res)
    print(json.dumps({k: v for k, v in res.items() if k != "rows"}, indent=1))
    return 0


def fit_temperature(probs: list[list[float]], y: list[int]) -> float:
    """The one temperature T maximising the likelihood of the true action under p^(1/T)
    (renormalised over the actions) on the dev prefix decisions."""
    from scipy.optimize import minimize_scalar

    from nsa.live.pipeline import hedge_weights

    P = np.asarray(probs, dtype=float)

    def nll(log_t: float) -> float:
        w = np.array([hedge_weights(p, float(np.exp(log_t))) for p in P])
        return -float(np.sum(np.log(np.maximum(w[np.arange(len(y)), y], 1e-300))))

    r = minimize_scalar(nll, bounds=(np.log(0.05), np.log(1000.0)), method="bounded")
    return float(np.exp(r.x))


def shown_frames(ev: dict[str, Any], n_frames: int, fps: float, min_confidence: float) -> list[str]:
    """Per frame of event ``ev`` (live's event dict), what was shown: the applied choice's action
    when animated, ``hedge`` when it was a hedge, ``none`` when not animated."""
    from live_real_voices import _shown

    onset = int(round(ev["onset_s"] * fps))
    end = n_frames if ev["offset_s"] is None else int(round(ev["offset_s"] * fps))
    applied = [(int(round(c["applied_at_s"] * fps)) - onset, _shown(c, min_confidence)) for c in ev["choices"]]
    out = []
    for f in range(max(end - onset, 1)):
        now = "none"
        for k, s in applied:
            if k <= f:
                now = s
        out.append(now)
    return out


def label_scores(rows: list[dict[str, Any]], keys: list[str]) -> dict[str, Any]:
    labels = [r["label"] for r in rows]
    out: dict[str, Any] = {"clips": len(rows)}
    out["weighted"] = float(np.mean([r["weighted"] == lab for r, lab in zip(rows, labels)]))
    for k in keys:
        out[f"at_{k}"] = float(np.mean([r["at"].get(k, "none") == lab for r, lab in zip(rows, labels)]))
    frames = [(s, r["label"]) for r in rows for s in r["per_frame"]]
    committed = [(s, lab) for s, lab in frames if s not in ("hedge", "none")]
    out["frame_accuracy"] = float(np.mean([s == lab for s, lab in frames])) if frames else None
    out["committed_frame_accuracy"] = float(np.mean([s == lab for s, lab in committed])) if committed else None
    out["coverage"] = len(committed) / len(frames) if frames else None
    out["hedged_frames"] = int(sum(s == "hedge" for s, _ in frames))
    out["weighted_per_action"] = {a: float(np.mean([r["weighted"] == a for r in rows if r["label"] == a]))
                                  for a in dict.fromkeys(labels)}
    out["weighted_counts"] = dict(Counter(r["weighted"] for r in rows))
    fm = [r["first_motion_frames"] for r in rows if r["first_motion_frames"] is not None]
    out["first_motion_frames"] = {"p50": float(np.median(fm)) if fm else None,
                                  "p95": float(np.percentile(fm, 95)) if fm else None,
                                  "max": int(max(fm)) if fm else None, "n": len(fm)}
    return out


def measure(args: argparse.Namespace) -> int:
    from live_real_voices import DECISION_S, LiveRun
    from live_vs_replay import replay_events

    from nsa.cli import _live_retarget
    from nsa.corpus.make import TakeSpec, generate_take
    from nsa.corpus.voice_world import WORLD_VERSION, world_take
    from nsa.hmm.bank_classifier import bank_actions, default_classifier
    from nsa.hmm.train import default_bank
    from nsa.hmm.world_bank import world_adapted
    from nsa.live.config import LiveConfig
    from nsa.live.pipeline import bank_neutral_face
    from nsa.live.replay import synthesize_clip
    from nsa.live.stream import ChannelFrames
    from nsa.parallel import bound_thread_pools
    from robot.config import load_rig

    bound_thread_pools()
    t0, load0 = time.perf_counter(), os.getloadavg()
    corpus_bank = default_bank()
    clf = default_classifier(corpus_bank)
    bank = world_adapted(corpus_bank)
    rig, cfg0 = load_rig(), LiveConfig.load()
    cfg0 = dataclasses.replace(cfg0, hedge_confidence=0.0)
    chosen = json.loads(OUT.read_text())["dev"]  # the dev rule's numbers (amendment A1)
    tau, temp = chosen["chosen_tau"], chosen["hedge_temperature"]
    cfg1 = dataclasses.replace(cfg0, hedge_confidence=tau, hedge_max_s=HEDGE_MAX_S, hedge_temperature=temp)
    fps = float(bank.fps)
    keys = [f"{t:g}" for t in (*DECISION_S, cfg0.settle_s)]
    retarget = _live_retarget(bank, rig)
    rest = bank_neutral_face(bank).ravel()

    class Sink:
        def __init__(self) -> None:
            self.frames: list[np.ndarray] = []

        def put(self, frame: int, values: np.ndarray) -> None:
            self.frames.append(np.array(values, dtype=float))

        def stats(self) -> dict[str, Any]:
            return {}

    class Run(LiveRun):
        """LiveRun that also keeps the marker-space output and the per-frame shown action."""

        def clip(self, samples: np.ndarray) -> dict[str, Any]:
            from nsa.cli import build_gate
            from nsa.live.pipeline import LivePipeline
            from nsa.live.sources import ArraySource
            from nsa.motion.plan import Caps

            gate, clock = build_gate("mock", self.rig)
            pipe = LivePipeline(self.bank, self.retarget, gate, classifier=self.classifier, config=self.cfg,
                                frame_clock=clock, caps=Caps.from_servos(self.rig.servos))
            pipe._synths, pipe._gestures = self._synths, self._gestures
            sink = Sink()
            pipe._channels = ChannelFrames(sink, rest)  # the marker-space twin of the servo output
            res = pipe.run(ArraySource(samples.astype(np.float32), self.bank.sr))
            q = np.array([[w.targets[n] for n in self.rig.servo_names] for w in gate.backend.writes])
            out = self.summarise(res.events, q, pipe.fps)
            out["markers"] = np.array(sink.frames).reshape(len(sink.frames), -1, 3)
            ev = res.events[0] if res.events else None
            out["span"] = None if ev is None else (int(round(ev["onset_s"] * fps)),
                                                   len(q) if ev["offset_s"] is None else int(round(ev["offset_s"] * fps)))
            out["per_frame"] = [] if ev is None else shown_frames(ev, len(q), fps, self.cfg.min_confidence)
            out["hedged_choices"] = 0 if ev is None else int(sum(bool(c.get("hedged")) for c in ev["choices"]))
            return out

    runs = {"V0 shipped": Run(bank, clf, rig, retarget, cfg0), "V1 hedge": Run(bank, clf, rig, retarget, cfg1)}
    if args.diagnostic:  # D1: V1 with its mixture collapsed to the top action (motion only, no rule)
        runs = {"D1 top-action gestures": Run(bank, clf, rig, retarget,
                                              dataclasses.replace(cfg1, hedge_temperature=0.01))}
    res: dict[str, Any] = {"hedge_confidence": tau, "hedge_temperature": temp, "hedge_max_s": HEDGE_MAX_S,
                           "machine": f"{platform.machine()} {os.cpu_count()} cores, shared"}
    # -- labels: synthetic held-out speakers
    label_rows: dict[str, list[dict[str, Any]]] = {k: [] for k in runs}
    if not args.no_labels:
        for i in range(TEST_FIRST, TEST_FIRST + TEST_N):
            for a in bank_actions(corpus_bank):
                audio, _ = world_take(i, a, 1, 0, bank.sr)
                for name, run in runs.items():
                    r = run.clip(audio)
                    row = {"speaker": i, "label": a, "weighted": r["weighted"], "at": r["at"],
                           "per_frame": r["per_frame"], "first_motion_frames": r["first_motion_frames"],
                           "hedged_choices": r["hedged_choices"]}
                    label_rows[name].append(row)
                print(i, a, {n: (v[-1]["weighted"], v[-1]["first_motion_frames"]) for n, v in label_rows.items()},
                      flush=True)
        res["labels"] = {"data": f"voice world v{WORLD_VERSION} seed 0, speakers {TEST_FIRST + 1}-"
                                 f"{TEST_FIRST + TEST_N}, one take per action",
                         **{n: label_scores(v, keys) for n, v in label_rows.items()},
                         "first_motion_later_under_V1": int(sum(
                             (b["first_motion_frames"] or 10**6) > (a["first_motion_frames"] or 10**6)
                             for a, b in zip(label_rows["V0 shipped"], label_rows["V1 hedge"]))),
                         "rows": {n: [{k: v for k, v in r.items() if k != "per_frame"} for r in rows]
                                  for n, rows in label_rows.items()}}
        _merge("measure", res)
    # -- motion: corpus performers with true markers
    prep = bank.preprocessor
    lag = cfg0.lag
    motion: dict[str, list[dict[str, Any]]] = {k: [] for k in (*runs, *(() if args.diagnostic else ("replay",)))}
    for p in PERFORMERS:
        takes = {}
        for a in bank_actions(corpus_bank):
            spec = TakeSpec(perf_index=p, action=a, take=0, seed=0, fps=int(fps), sr=int(bank.sr),
                            noise_mm=0.0, dropouts=0.0)
            audio, x, _ = generate_take(spec)
            takes[a] = (audio, prep.align(x)[0])
        offset = prep.offset_for("unseen", np.concatenate([t[1] for t in takes.values()]))
        for a, (audio, al) in takes.items():
            gt = al + offset[None]
            spans = {}
            for name, run in runs.items():
                r = run.clip(audio)
                face = prep.align(r["markers"])[0]
                span = r["span"]
                spans[name] = span
                if span is None:
                    motion[name].append({"performer": p, "label": a, "same_mm": None, "content_mm": None})
                    continue
                on, off = span
                n = min(off, len(face), len(gt))
                same = float(np.sqrt(((face[on:n] - gt[on:n]) ** 2).sum(-1).mean()))
                c0 = max(on, lag)
                content = float(np.sqrt(((face[c0:n] - gt[c0 - lag:n - lag]) ** 2).sum(-1).mean()))
                motion[name].append({"performer": p, "label": a, "same_mm": same, "content_mm": content,
                                     "weighted": r["weighted"], "first_motion_frames": r["first_motion_frames"],
                                     "hedged_choices": r["hedged_choices"], "frames": n - on})
            if args.diagnostic:
                continue
            markers, info = synthesize_clip(corpus_bank, audio, clf, cfg0.bank_weight, cfg0.min_confidence,
                                            detect=dict(cfg0.detect))
            face = prep.align(markers)[0]
            span = spans.get("V0 shipped")
            if span is None:
                motion["replay"].append({"performer": p, "label": a, "same_mm": None})
            else:
                on, off = span
                n = min(off, len(face), len(gt))
                motion["replay"].append({"performer": p, "label": a, "action": info["action"],
                                         "same_mm": float(np.sqrt(((face[on:n] - gt[on:n]) ** 2).sum(-1).mean()))})
            print(p, a, {k: v[-1].get("same_mm") for k, v in motion.items()}, flush=True)
    _ = replay_events  # (the label protocol's replay side is tools/live_vs_replay.py's)

    def mean(rows: list[dict[str, Any]], key: str) -> float | None:
        v = [r[key] for r in rows if r.get(key) is not None]
        return float(np.mean(v)) if v else None

    res["motion"] = {"data": f"corpus performers P{PERFORMERS[0] + 1:02d}-P{PERFORMERS[-1] + 1:02d}, take 0, "
                             "seed 0, the default corpus's channel",
                     **{n: {"same_frame_rms_mm": mean(v, "same_mm"), "content_rms_mm": mean(v, "content_mm"),
                            "clips": len(v)} for n, v in motion.items()},
                     "per_action": {n: {a: mean([r for r in v if r["label"] == a], "same_mm")
                                        for a in bank_actions(corpus_bank)} for n, v in motion.items()},
                     "first_motion_frames": {n: label_scores([{**r, "at": {}, "per_frame": [], "weighted": r.get("weighted")}
                                                              for r in motion[n]], [])["first_motion_frames"]
                                             for n in runs},
                     "rows": motion}
    res["seconds"] = time.perf_counter() - t0
    res["load_average"] = [load0[0], os.getloadavg()[0]]
    _merge("diagnostic_D1" if args.diagnostic else "measure", res)
    print(json.dumps({k: ({kk: vv for kk, vv in v.items() if kk != "rows"} if isinstance(v, dict) else v)
                      for k, v in res.items()}, indent=1))
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("dev")
    m = sub.add_parser("measure")
    m.add_argument("--no-labels", action="store_true")
    m.add_argument("--diagnostic", action="store_true", help="D1 only (motion set): V1 with a one-hot mixture")
    args = ap.parse_args(argv)
    return dev(args) if args.cmd == "dev" else measure(args)


if __name__ == "__main__":
    raise SystemExit(main())
