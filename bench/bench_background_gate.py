"""The background gate (``nsa.background_gate``, config/live.toml ``[select] background_gate``) against
its pre-registered rule (docs/results/real_voices.md "Session 32: L"): S = the shipped default (the
shipped detector, the default classifier with its speech gate), G = S + the background gate.

Every clip is segmented once by the detector (``clip_events`` as ``nsa replay`` runs it) and each
event gets replay's per-event choice (``choose_model``, animated as ``synthesize_clip`` decides: a
model, an action, confidence >= ``min_confidence``) under S and under G; a clip's action is its
first animated event's ("none" when nothing is animated), as replay's top-level field. Part
``quiet`` also replays each clip under G with ``synthesize_clip`` itself.

* ``quiet`` (a): session 30's seed-28 clip and near-silent starts (``bench_noise_events.quiet_start_clip``:
  0.05-0.2 s at -70 dBFS, then babble8, babble12, vbabble6 at -30/-40/-50 dBFS, 48 kHz, 10 s);
* ``noise`` (b): every kind of ``bench_noise_events.ALL_KINDS``, -70..-30 dBFS, 48 and 16 kHz: the
  shipped detector's events and the plain detector's (P: ``level_s`` 0);
* ``corpus`` (c): the 256 default-corpus takes;
* ``room`` (d): takes of P01-P08, every action, default channel model, alone and with 50 Hz hum and
  12-talker babble at 15 dB SNR (``bench_noise_events.mix``);
* ``world`` (e): fresh voice-world speakers (``--world-first`` on, world 4) through the corpus channel
  (``nsa.corpus.channel.CHANNEL_RANGES``: 5-35 dB SNR stationary or babble noise).

    python bench/bench_background_gate.py --only quiet noise corpus room world --seeds 32 33 34 --json FILE
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_noise_events as b  # noqa: E402

ACTIONS = ("laugh", "cry", "sneeze", "yawn")


class Models:
    """The default bank and classifier, the background gate, the shipped [detect] and [select]."""

    def __init__(self) -> None:
        from nsa.app.synthesize import bank_and_classifier
        from nsa.hmm.bank_classifier import default_background_gate
        from nsa.hmm.train import default_bank
        from nsa.live.config import LiveConfig

        self.bank, self.clf = bank_and_classifier(default_bank(), default="default")
        self.gate = default_background_gate(self.bank)
        self.cfg = LiveConfig.load()
        self.shipped = dict(self.cfg.detect)
        self.plain = {**self.shipped, "level_s": 0.0}

    def events(self, x: np.ndarray, detect: dict[str, Any]) -> list[dict[str, Any]]:
        """Every event of clip ``x`` (the bank's rate) under ``detect``, with S's and G's choice."""
        from nsa.live.choose import choose_model
        from nsa.live.events import EventDetector, clip_events

        A = self.bank.audio_features(x)
        rows = []
        for ev in clip_events(x, self.bank.sr, self.bank.fps, A, self.bank.features,
                              EventDetector(fps=self.bank.fps, **detect)):
            Ae = A[ev.onset:ev.offset]
            row: dict[str, Any] = {"start_s": ev.onset / self.bank.fps, "end_s": ev.offset / self.bank.fps}
            for v, gate in (("S", None), ("G", self.gate)):
                self.clf.background_gate_ = gate
                ch = choose_model(self.bank, Ae, self.clf, self.cfg.bank_weight)
                row[f"action_{v}"] = ch.action
                row[f"confidence_{v}"] = round(float(ch.confidence), 4)
                row[f"gated_by_{v}"] = ch.gated_by
                row[f"animated_{v}"] = bool(ch.model is not None and ch.action not in ("other", "unknown")
                                            and ch.confidence >= self.cfg.min_confidence)
            self.clf.background_gate_ = None
            rows.append(row)
        return rows

    def replay_g(self, x: np.ndarray) -> int:
        """Animated events of ``synthesize_clip`` (as ``nsa replay``) under G."""
        from nsa.live.replay import synthesize_clip

        self.clf.background_gate_ = self.gate
        try:
            info = synthesize_clip(self.bank, x, self.clf, self.cfg.bank_weight, self.cfg.min_confidence, self.shipped)[1]
        finally:
            self.clf.background_gate_ = None
        return sum(bool(ev["animated"]) for ev in info["events"])


def clip_row(evs: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"events": evs}
    for v in ("S", "G"):
        first = next((e for e in evs if e[f"animated_{v}"]), None)
        out[f"action_{v}"] = first[f"action_{v}"] if first else "none"
        out[f"animated_{v}"] = sum(e[f"animated_{v}"] for e in evs)
    return out


def quiet_part(m: Models, seeds: list[int]) -> dict[str, Any]:
    clips = [("seed28", lambda: b.noise_clip("babble8", -30, 28, b.SR))]
    clips += [(f"quiet {k} {lv} {s}", (lambda k=k, lv=lv, s=s: b.quiet_start_clip(k, lv, s)))
              for k in ("babble8", "babble12", "vbabble6") for lv in (-30, -40, -50) for s in seeds]
    rows = []
    for name, make in clips:
        x = make()
        row = {"clip": name, **clip_row(m.events(x, m.shipped)), "replay_animated_G": m.replay_g(x)}
        rows.append(row)
        print("[quiet]", name, row["animated_S"], row["animated_G"], row["replay_animated_G"], flush=True)
    return {"rows": rows, "summary": {"clips": len(rows), "events_S": sum(len(r["events"]) for r in rows),
                                      "animated_S": sum(r["animated_S"] for r in rows),
                                      "animated_G": sum(r["animated_G"] for r in rows),
                                      "replay_animated_G": sum(r["replay_animated_G"] for r in rows),
                                      "clips_animated_S": sum(r["animated_S"] > 0 for r in rows)}}


def noise_part(m: Models, seeds: list[int]) -> dict[str, Any]:
    rows = []
    for kind in b.ALL_KINDS:
        for level in b.LEVELS:
            for seed in seeds:
                for sr in b.RATES:
                    x = b.noise_clip(kind, level, seed, sr)
                    row = {"kind": kind, "level_dbfs": level, "seed": seed, "sr": sr,
                           "shipped": clip_row(m.events(x, m.shipped)), "plain": clip_row(m.events(x, m.plain))}
                    rows.append(row)
            print("[noise]", kind, level, flush=True)
    p_events = [e for r in rows for e in r["plain"]["events"]]
    s_events = [e for r in rows for e in r["shipped"]["events"]]
    return {"rows": rows, "summary": {
        "clips": len(rows), "shipped_events": len(s_events),
        "shipped_animated_S": sum(e["animated_S"] for e in s_events),
        "shipped_animated_G": sum(e["animated_G"] for e in s_events),
        "plain_events": len(p_events), "plain_other_G": sum(e["action_G"] == "other" for e in p_events),
        "plain_other_S": sum(e["action_S"] == "other" for e in p_events),
        "plain_animated_S": sum(e["animated_S"] for e in p_events),
        "plain_animated_G": sum(e["animated_G"] for e in p_events),
        "plain_not_other_G": [(r["kind"], r["level_dbfs"], r["seed"], r["sr"], e["start_s"], e["end_s"], e["action_G"])
                              for r in rows for e in r["plain"]["events"] if e["action_G"] != "other"]}}


def take_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    return {"clips": len(rows), "animated_S": sum(r["animated_S"] > 0 for r in rows),
            "animated_G": sum(r["animated_G"] > 0 for r in rows),
            "lost": [r["take"] for r in rows if r["animated_S"] > 0 and r["animated_G"] == 0],
            "same_action": sum(r["action_S"] == r["action_G"] for r in rows),
            "differ": [(r["take"], r["action_S"], r["action_G"]) for r in rows if r["action_S"] != r["action_G"]],
            "correct_S": sum(r["action_S"] == r.get("true_action") for r in rows),
            "correct_G": sum(r["action_G"] == r.get("true_action") for r in rows),
            "events_gated_background": sum(e["gated_by_G"] == "background" for r in rows for e in r["events"]),
            "events": sum(len(r["events"]) for r in rows)}


def corpus_part(m: Models) -> dict[str, Any]:
    from nsa.corpus import default_corpus
    from nsa.io.audio import load_audio

    rows = []
    for f in sorted((Path(default_corpus()) / "audio").glob("*.wav")):
        x = load_audio(f, sr=m.bank.sr, warn_clipping=False).samples.astype(np.float64)
        rows.append({"take": f.stem, "true_action": next((a for a in ACTIONS if a in f.stem), None),
                     **clip_row(m.events(x, m.shipped))})
    print("[corpus]", len(rows), flush=True)
    return {"rows": rows, "summary": take_summary(rows)}


def room_part(m: Models, takes: list[int], seeds: list[int]) -> dict[str, Any]:
    from nsa.corpus.make import TakeSpec, generate_take

    rows = []
    for p in range(8):
        for ai, action in enumerate(ACTIONS):
            for take in takes:
                spec = TakeSpec(p, action, take, 0, 60, b.SR, 0.3, 1.5, "world")
                audio = generate_take(spec)[0].astype(np.float64)
                seed = seeds[take % len(seeds)]
                for cond in ("clean", "hum50", "babble12"):
                    x = audio if cond == "clean" else b.mix(audio, cond, 15.0, [seed, p, ai, take])
                    rows.append({"take": spec.take_id, "cond": cond, "true_action": action,
                                 "noise_seed": None if cond == "clean" else seed, **clip_row(m.events(x, m.shipped))})
            print("[room]", p, action, flush=True)
    return {"rows": rows, "summary": {c: take_summary([r for r in rows if r["cond"] == c])
                                      for c in ("clean", "hum50", "babble12")}}


def world_part(m: Models, first: int, speakers: int) -> dict[str, Any]:
    from nsa.corpus.channel import CHANNEL_RANGES, apply_channel, draw_channel
    from nsa.corpus.voice_world import world_take

    rows = []
    for index in range(first, first + speakers):
        for ai, action in enumerate(ACTIONS):
            x, _ = world_take(index, action, 1, 0, m.bank.sr, channel=False)
            rng = np.random.default_rng([index, ai, 0xE5E])
            ch = draw_channel(rng, CHANNEL_RANGES)
            y = np.asarray(apply_channel(np.asarray(x, dtype=np.float64), m.bank.sr, ch, rng), dtype=np.float64)
            rows.append({"take": f"W{index + 1:03d}_{action}", "true_action": action, "channel": ch.to_dict(),
                         **clip_row(m.events(y, m.shipped))})
        if (index - first) % 20 == 19:
            print("[world]", index + 1 - first, flush=True)
    s = take_summary(rows)
    s["takes_with_an_event_gated"] = sum(any(e["gated_by_G"] == "background" for e in r["events"]) for r in rows)
    return {"rows": rows, "summary": s}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", default=["quiet"], choices=["quiet", "noise", "corpus", "room", "world"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[32, 33, 34])
    ap.add_argument("--room-takes", type=int, nargs="+", default=[37, 38, 39, 40])
    ap.add_argument("--world-first", type=int, default=300)
    ap.add_argument("--world-speakers", type=int, default=120)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    t0 = time.time()
    m = Models()
    out: dict[str, Any] = {"loadavg_start": os.getloadavg(), "limits": {**m.gate.limits_, "max": m.gate.limit_}}
    for part in args.only:
        if part == "quiet":
            out[part] = quiet_part(m, args.seeds)
        elif part == "noise":
            out[part] = noise_part(m, args.seeds)
        elif part == "corpus":
            out[part] = corpus_part(m)
        elif part == "room":
            out[part] = room_part(m, args.room_takes, args.seeds)
        else:
            out[part] = world_part(m, args.world_first, args.world_speakers)
        print(part, json.dumps(out[part]["summary"], default=str), flush=True)
    out["seconds"], out["loadavg_end"] = time.time() - t0, os.getloadavg()
    print(f"{out['seconds']:.0f} s, load {out['loadavg_end']}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=str))


if __name__ == "__main__":
    main()
