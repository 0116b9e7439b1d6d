"""What ``nsa live`` (no profile, no ``--model``) shows on real voices: each laugh/cry/sneeze/yawn
clip of ``../shared/data/nonverbal`` streamed through the live pipeline as the CLI builds it,
and the same for held-out synthetic world speakers (issue 9; docs/results/live_real_voices.md).

Replay classifies a whole event (tools/real_voices.py); live decides at the event's onset on
the first ``first_s`` and revises every ``revise_s`` until ``settle_s`` (config/live.toml
``[select]``, ``nsa.live.pipeline``). Each clip is one ``LivePipeline.run`` on an
``ArraySource`` read faster than real time (selection in line: deterministic, the same
decisions as a real-time run whose worker keeps up), the mock backend on a frame clock, the
rig's caps, the default retarget: ``nsa live FILE --backend mock --no-profile`` without the
CLI's printing. Per clip, of its first event:

* ``at``: the action shown (animated; "none" if not) once the event is 0.15 / 0.4 / 0.65 /
  0.9 s old and at ``settle_s`` (the choice last applied by then);
* ``weighted``: the action shown for most of the event's frames (unanimated frames: "none");
* ``first_motion_frames``: frames from the detector's onset to the first command moving a mouth
  or brow servo 0.02 rad from its pose at the onset (docs/results/latency.md's content latency).

``--variant`` picks the classifier: ``default`` (what ``nsa live`` ships: ``default_classifier``)
or ``whole`` / ``prefix`` (``build_classifier``); ``--replay`` adds replay's metric
(tools/real_voices.py's ``measure``) on the real clips with the same classifier.
``--dev N``: only the classifier-level dev set (``dev_prefixes``), no live runs. Results are merged
into the JSON under the variant's name; no per-clip rows of the real clips are written (they
would name the recordings).

    .venv/bin/python tools/live_real_voices.py [--variant default] [--world 20] [--no-real]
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

DECISION_S = (0.15, 0.4, 0.65, 0.9)
FACE = ("jaw", "lip", "corner", "brow")
WORLD_FIRST = 200  # held-out world speakers start here (tools/world_dev.py)


def _shown(choice: dict[str, Any], min_confidence: float) -> str:
    animated = choice["model"] is not None and choice["confidence"] >= min_confidence \
        and choice["action"] not in ("other", "unknown")
    return str(choice["action"]) if animated else "none"


def _first_motion(q: np.ndarray, onset: int, face: np.ndarray, rad: float = 0.02) -> int | None:
    dev = np.abs(q[onset:, face] - q[onset, face]).max(axis=1)
    hit = np.flatnonzero(dev >= rad)
    return int(hit[0]) if len(hit) else None


class LiveRun:
    """The pieces ``nsa live`` builds once (bank, classifier, retarget, rig); ``clip`` streams one
    clip through a fresh pipeline."""

    def __init__(self, bank: Any, classifier: Any, rig: Any, retarget: Any, cfg: Any, speech_prefix_gate: Any = None):
        self.bank, self.classifier, self.rig, self.retarget, self.cfg = bank, classifier, rig, retarget, cfg
        self.speech_prefix_gate = speech_prefix_gate  # nsa.speech_gate.PrefixGate (tools/live_speech_prefix.py)
        self.face = np.array([any(p in n for p in FACE) for n in rig.servo_names])
        self._synths: dict[str, Any] = {}
        self._gestures: dict[str, Any] = {}

    def clip(self, samples: np.ndarray) -> dict[str, Any]:
        from nsa.cli import build_gate
        from nsa.live.pipeline import LivePipeline
        from nsa.live.sources import ArraySource
        from nsa.motion.plan import Caps

        gate, clock = build_gate("mock", self.rig)
        pipe = LivePipeline(self.bank, self.retarget, gate, classifier=self.classifier, config=self.cfg,
                            frame_clock=clock, caps=Caps.from_servos(self.rig.servos),
                            speech_prefix_gate=self.speech_prefix_gate)
        # the synthesisers and gestures hold no per-session state a run does not reset; building
        # them once (nsa live's warm_up) instead of per clip saves minutes, not behaviour
        pipe._synths, pipe._gestures = self._synths, self._gestures
        res = pipe.run(ArraySource(samples.astype(np.float32), self.bank.sr))
        mock = gate.backend
        q = np.array([[w.targets[n] for n in self.rig.servo_names] for w in mock.writes])
        return self.summarise(res.events, q, pipe.fps)

    def summarise(self, events: list[dict[str, Any]], q: np.ndarray, fps: float) -> dict[str, Any]:
        if not events:
            return {"events": 0, "at": {}, "weighted": "none", "first_motion_frames": None, "provisional_shown": False,
                    "animated_frames": 0, "animated_frames_all": 0}
        ev = events[0]
        onset = int(round(ev["onset_s"] * fps))
        end = len(q) if ev["offset_s"] is None else int(round(ev["offset_s"] * fps))
        mc = self.cfg.min_confidence
        made = [(int(round(c["at_s"] * fps)) - onset, _shown(c, mc)) for c in ev["choices"]]
        applied = [(int(round(c["applied_at_s"] * fps)) - onset, _shown(c, mc)) for c in ev["choices"]]

        def latest(choices: list[tuple[int, str]], frame: int) -> str:
            now = "none"
            for f, s in choices:
                if f <= frame:
                    now = s
            return now

        # at t: the choice made on the event's first t s (shown one frame later)
        at = {f"{t:g}": latest(made, int(round(t * fps))) for t in (*DECISION_S, self.cfg.settle_s)}
        per = [latest(applied, f) for f in range(max(end - onset, 1))]
        vals, counts = np.unique(per, return_counts=True)
        return {"events": len(events), "at": at, "weighted": str(vals[int(np.argmax(counts))]),
                "animated_frames": sum(s != "none" for s in per),
                "animated_frames_all": sum(self.animated_frames(e, len(q), fps) for e in events),
                "duration_s": (end - onset) / fps,
                "first_motion_frames": _first_motion(q, onset, self.face) if onset < len(q) else None,
                # the provisional choice starts the onset gesture only when it is animated
                "provisional_shown": bool(made) and made[0][1] != "none"}


    def animated_frames(self, ev: dict[str, Any], n_frames: int, fps: float) -> int:
        """Frames of event ``ev`` with an animated choice applied."""
        onset = int(round(ev["onset_s"] * fps))
        end = n_frames if ev["offset_s"] is None else int(round(ev["offset_s"] * fps))
        shown = [(int(round(c["applied_at_s"] * fps)), _shown(c, self.cfg.min_confidence) != "none")
                 for c in ev["choices"]]
        return sum(next((s for f, s in reversed(shown) if f <= k), False) for k in range(onset, end))


def score(rows: list[tuple[str, dict[str, Any]]], settle_s: float) -> dict[str, Any]:
    """Accuracy at each decision time and frame-weighted, recall per action, first motion."""
    from nsa.markers import ACTIONS

    labels = [lab for lab, _ in rows]
    keys = [f"{t:g}" for t in (*DECISION_S, settle_s)]
    out: dict[str, Any] = {"clips": len(rows)}
    for k in keys:
        got = [r["at"].get(k, "none") for _, r in rows]
        out[f"at_{k}"] = {"accuracy": float(np.mean([g == lab for g, lab in zip(got, labels)])),
                          "recall": {a: float(np.mean([g == a for g, lab in zip(got, labels) if lab == a]))
                                     for a in ACTIONS if a in labels}}
    got = [r["weighted"] for _, r in rows]
    out["weighted"] = {"accuracy": float(np.mean([g == lab for g, lab in zip(got, labels)])),
                       "recall": {a: float(np.mean([g == a for g, lab in zip(got, labels) if lab == a]))
                                  for a in ACTIONS if a in labels},
                       "confusion": {c: {g: sum(x == g for x, lab in zip(got, labels) if lab == c)
                                         for g in (*ACTIONS, "none")} for c in ACTIONS if c in labels}}
    fm = [r["first_motion_frames"] for _, r in rows if r["first_motion_frames"] is not None]
    out["first_motion_frames"] = {"p50": float(np.median(fm)) if fm else None,
                                  "p95": float(np.percentile(fm, 95)) if fm else None,
                                  "max": int(max(fm)) if fm else None, "n": len(fm)}
    out["provisional_unshown"] = int(sum(not r["provisional_shown"] for _, r in rows))
    out["first_motion_over_4_frames"] = int(sum(f > 4 for f in fm))
    out["events_per_clip"] = float(np.mean([r["events"] for _, r in rows]))
    out["no_event"] = int(sum(r["events"] == 0 for _, r in rows))
    return out


def dev_prefixes(held_out: int, jobs: int) -> dict[str, Any]:
    """The dev set: held-out world speakers' events (``WORLD_FIRST`` on), each cut as the live
    path cuts it (its first 0.15-1.0 s from the onset) and whole (replay), classified by the
    default recipe's four-class classifier trained on whole events and on whole events plus their
    onset prefixes (``onset_prefixes``). No real data."""
    from nsa.classify import ActionClassifier
    from nsa.hmm.bank_classifier import PREFIX_S, bank_actions, bank_takes, cached_world_clips, \
        onset_prefixes, world_clips
    from nsa.hmm.train import default_bank

    bank = default_bank()
    acts = bank_actions(bank)
    X, y, g = cached_world_clips(acts, bank.sr, bank.fps, bank.features, n_jobs=jobs)
    Xb, yb, gb = bank_takes(bank)
    X, y, g = X + Xb, y + yb, g + gb
    Xt, yt, _ = world_clips(acts, bank.sr, bank.fps, bank.features, held_out, 0, jobs, WORLD_FIRST)
    out: dict[str, Any] = {"held_out": f"world speakers {WORLD_FIRST + 1}-{WORLD_FIRST + held_out}",
                           "clips": len(yt)}
    recipes = {"whole": (X, y, g), "prefix": onset_prefixes(X, y, g, bank.fps),
               "live_only": onset_prefixes(X, y, g, bank.fps, whole=False)}
    for name, (Xa, ya, ga) in recipes.items():
        clf = ActionClassifier(fps=bank.fps, sr=bank.sr, features=bank.features, max_false_reject=0.0)
        t = time.perf_counter()
        clf.fit(Xa, ya, ga)
        row: dict[str, Any] = {"train_clips": len(ya), "fit_seconds": time.perf_counter() - t}
        for s in (*PREFIX_S, None):
            n = None if s is None else max(3, int(round(s * bank.fps)))
            pred = [clf.predict(A[:n])[0] for A in Xt]
            row["whole" if s is None else f"{s:g}"] = float(np.mean([p == c for p, c in zip(pred, yt)]))
        out[name] = row
        print(name, json.dumps(row), flush=True)
    return out


def build_classifier(bank: Any, variant: str) -> Any:
    """``default``: what ``nsa live`` uses (``default_classifier(bank)``);
    ``whole`` / ``prefix``: the four-class recipe of the default classifier before the speech
    ``other`` (the world's and the bank's action events), on whole events / with their onset
    prefixes (so the prefix change is measured alone, whatever else the default learns)."""
    from nsa.classify import ActionClassifier
    from nsa.hmm.bank_classifier import default_classifier, onset_prefixes, training_clips

    if variant == "default":
        return default_classifier(bank)
    X, y, g = training_clips(bank)
    if variant == "prefix":
        X, y, g = onset_prefixes(X, y, g, bank.fps)
    return ActionClassifier(fps=bank.fps, sr=bank.sr, features=bank.features, max_false_reject=0.0).fit(X, y, g)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--folder", default=str(ROOT.parent / "shared" / "data" / "nonverbal"))
    ap.add_argument("--variant", default="default", choices=("default", "whole", "prefix"))
    ap.add_argument("--world", type=int, default=20, help="held-out world speakers (0: none)")
    ap.add_argument("--no-real", action="store_true")
    ap.add_argument("--replay", action="store_true", help="also replay's metric on the real clips with this classifier")
    ap.add_argument("--dev", type=int, default=0, help="only the classifier-level dev set on this "
                    "many held-out world speakers (no live runs, no real data)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "live_real_voices.json"))
    args = ap.parse_args(argv)
    from nsa.cli import _live_retarget
    from nsa.corpus.voice_world import WORLD_VERSION, world_take
    from nsa.hmm.bank_classifier import bank_actions
    from nsa.hmm.train import default_bank
    from nsa.hmm.world_bank import world_adapted
    from nsa.io.atomic import write_text
    from nsa.io.audio import load_audio
    from nsa.live.config import LiveConfig
    from nsa.markers import ACTIONS
    from nsa.parallel import bound_thread_pools
    from robot.config import load_rig

    bound_thread_pools()
    t0 = time.perf_counter()
    load0 = os.getloadavg()
    out = Path(args.out)
    doc = json.loads(out.read_text()) if out.is_file() else {}
    if args.dev:
        doc["dev_prefixes"] = {**dev_prefixes(args.dev, 2), "seconds": time.perf_counter() - t0,
                               "load_average": [load0[0], os.getloadavg()[0]]}
        write_text(out, json.dumps(doc, indent=1, sort_keys=True) + "\n")
        return 0
    corpus_bank = default_bank()
    clf = build_classifier(corpus_bank, args.variant)
    bank = world_adapted(corpus_bank)
    rig = load_rig()
    cfg = LiveConfig.load()
    run = LiveRun(bank, clf, rig, _live_retarget(bank, rig), cfg)
    res: dict[str, Any] = {"machine": f"{platform.machine()} {os.cpu_count()} cores, shared",
                           "classifier_classes": list(clf.classes_) if clf is not None else None,
                           "select": {"provisional_s": cfg.provisional_s, "first_s": cfg.first_s,
                                      "revise_s": cfg.revise_s, "settle_s": cfg.settle_s,
                                      "min_confidence": cfg.min_confidence}}
    if args.replay:  # replay's metric with this classifier (tools/real_voices.py's protocol)
        sys.path.insert(0, str(ROOT / "tools"))
        import csv

        from real_voices import measure

        folder = Path(args.folder)
        with (folder / "manifest.csv").open(newline="") as f:
            rows = [r for r in csv.DictReader(f) if r["label"] in ACTIONS]
        clips = [(load_audio(folder / r["file"], bank.sr).samples, r["label"]) for r in rows]
        rep = measure(bank, clips, clf, dict(cfg.detect))
        res["replay_real"] = {k: rep[k] for k in ("accuracy", "recall", "ood_fraction", "clips")}
        print("replay", json.dumps(res["replay_real"]), flush=True)
    if not args.no_real:
        import csv

        folder = Path(args.folder)
        with (folder / "manifest.csv").open(newline="") as f:
            rows = [r for r in csv.DictReader(f) if r["label"] in ACTIONS]
        got = [(r["label"], run.clip(load_audio(folder / r["file"], bank.sr).samples)) for r in rows]
        res["real"] = {"data": f"{folder.name}: {len(rows)} laugh/cry/sneeze/yawn clips",
                       **score(got, cfg.settle_s)}
        print(json.dumps(res["real"], indent=1), flush=True)
    if args.world:
        got = []
        for i in range(WORLD_FIRST, WORLD_FIRST + args.world):
            for a in bank_actions(corpus_bank):
                audio, _ = world_take(i, a, 1, 0, bank.sr)
                got.append((a, run.clip(audio)))
        res["world_held_out"] = {"data": f"voice world v{WORLD_VERSION} seed 0, speakers "
                                         f"{WORLD_FIRST + 1}-{WORLD_FIRST + args.world}, one take per action",
                                 **score(got, cfg.settle_s)}
        print(json.dumps(res["world_held_out"], indent=1), flush=True)
    res["seconds"] = time.perf_counter() - t0
    res["load_average"] = [load0[0], os.getloadavg()[0]]
    doc = json.loads(out.read_text()) if out.is_file() else {}
    doc[args.variant] = res
    write_text(out, json.dumps(doc, indent=1, sort_keys=True) + "\n")
    print(f"{args.variant}: {res['seconds']:.0f} s -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
