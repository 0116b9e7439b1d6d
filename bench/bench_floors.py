"""Front end 2's absolute floors against ``floors = "relative"`` or ``"relative-gated"`` (issue 9 item 1),
in one run.

Each variant's default bank (``nsa.hmm.train.default_bank`` with ``[features]`` plus ``floors``),
its default classifier and its voice-world widening, as ``nsa replay`` takes them with no profile
and no ``--model`` (``nsa.app.synthesize.bank_and_classifier``). Three checks, rules (d)-(f) of
docs/results/real_voices.md "Session 26: L" and "Session 27: V":

* ``channel``: ``bench_channel.py``'s default mode (P01/P02 take 9, seven copies a take, the
  shipped blend): same action as the pristine copy, RMS within 10 % of the pristine RMS;
* ``gain``: P06_{laugh,cry,sneeze,yawn}_02 of the default corpus at -20, -10, +10, +20 dB (what a
  float WAV of the scaled take holds) through replay's ``synthesize_clip``: marker RMS to the
  variant's own 0 dB output, every event's action;
* ``heldout``: takes 13-16 of P01-P08 (session 26 used 9-12, now looked at), every action, through
  the default corpus's channel model (the default bank trained on takes 1-8): replay's top-level
  action against the take's, and the clips where a variant finds no event that the first has.

    python bench/bench_floors.py [--variants absolute,relative-gated] [--only channel,gain,heldout] [--quick]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from _report import report

VARIANTS = ("absolute", "relative-gated")
GAINS_DB = (-20.0, -10.0, 10.0, 20.0)
GAIN_TAKES = tuple(f"P06_{a}_02" for a in ("laugh", "cry", "sneeze", "yawn"))
HELDOUT_TAKES = (13, 14, 15, 16)


def heldout_spec(performer: int, action: str, take: int) -> Any:
    """The held-out take as the default corpus would generate it (seed 0, 60 fps, 48 kHz, its world
    channel model): the same audio for every bench that reads these takes."""
    from nsa.corpus.make import TakeSpec

    return TakeSpec(performer, action, take, 0, 60, 48000, 0.3, 1.5, "world")


def shipped(floors: str) -> tuple[Any, Any, Any]:
    """(the world-widened default bank, its default classifier, the unwidened bank) with ``floors``."""
    import nsa.hmm.train as train
    from nsa.app.synthesize import bank_and_classifier
    from nsa.features import MfccConfig

    original = train.features_config
    train.features_config = lambda config=None: MfccConfig.resolve(original(config), floors=floors)
    try:
        bank = train.default_bank()
        assert bank.features.floors == floors
        widened, classifier = bank_and_classifier(bank, default="default")
    finally:
        train.features_config = original
    return widened, classifier, bank


def _replay(bank: Any, classifier: Any, samples: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
    from threadpoolctl import threadpool_limits

    from nsa.live.config import LiveConfig
    from nsa.live.replay import synthesize_clip

    with threadpool_limits(limits=1, user_api="blas"):
        return synthesize_clip(bank, samples, classifier, detect=dict(LiveConfig.load().detect))


def gain_rows(variants: dict[str, tuple[Any, Any, Any]]) -> list[dict[str, Any]]:
    from nsa.corpus import default_corpus
    from nsa.io.audio import load_audio
    from nsa.research.evaluate import rms_mm

    corpus = Path(default_corpus())
    rows = []
    for take in GAIN_TAKES:
        x = load_audio(corpus / "audio" / f"{take}.wav", warn_clipping=False).samples.astype(np.float64)
        for floors, (bank, clf, _) in variants.items():
            ref, info0 = _replay(bank, clf, x.astype(np.float32))
            acts0 = [e["action"] for e in info0["events"]]
            for g in GAINS_DB:
                m, info = _replay(bank, clf, (x * 10 ** (g / 20)).astype(np.float32))
                acts = [e["action"] for e in info["events"]]
                rows.append({"take": take, "floors": floors, "gain_db": g, "action": info["action"],
                             "action_0db": info0["action"], "events": acts, "events_0db": acts0,
                             "same_actions": acts == acts0 and info["action"] == info0["action"],
                             "start_s": info["events"][0]["start_s"] if info["events"] else None,
                             "start_s_0db": info0["events"][0]["start_s"] if info0["events"] else None,
                             "marker_rms_diff_mm": rms_mm(m, ref)})
    return rows


def heldout_rows(variants: dict[str, tuple[Any, Any, Any]], takes: Sequence[int]) -> list[dict[str, Any]]:
    from nsa.corpus.make import generate_take
    from nsa.markers import ACTIONS

    rows = []
    for p in range(8):
        for action in ACTIONS:
            for take in takes:
                spec = heldout_spec(p, action, take)
                audio = generate_take(spec)[0]
                for floors, (bank, clf, _) in variants.items():
                    _, info = _replay(bank, clf, audio)
                    rows.append({"take": spec.take_id, "floors": floors, "true_action": action,
                                 "action": info["action"], "correct": info["action"] == action,
                                 "events": len(info["events"]), "digital_zeros": float(np.mean(audio == 0))})
    return rows


def lost_events(rows: list[dict[str, Any]], first: str, other: str) -> list[str]:
    """Takes where ``first`` finds an event and ``other`` none."""
    has = {(r["take"], r["floors"]): r["events"] > 0 for r in rows}
    return sorted(t for (t, f), e in has.items() if f == first and e and not has[(t, other)])


def channel_rows(variants: dict[str, tuple[Any, Any, Any]], quick: bool) -> list[dict[str, Any]]:
    from bench_channel import blends, invariance, summarise

    out = []
    for floors, (bank, clf, _) in variants.items():
        with tempfile.TemporaryDirectory() as tmp:
            hows = {"blend": blends(False)["blend"]}
            rows = invariance(bank, clf, Path(tmp), ("P01",) if quick else ("P01", "P02"), 9, hows)
        total = summarise(rows, "blend")
        within = sum(abs(r["rms_ratio"] - 1) <= 0.10 for r in rows if r["copy"] != "wav_48k")  # as summarise
        out.append({"floors": floors, **{k: v for k, v in total.items() if not isinstance(v, (list, dict))},
                    "copies_within_10pct": int(within), "per_copy": rows})
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default="channel,gain,heldout")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="floors values; the first is the baseline")
    ap.add_argument("--quick", action="store_true", help="P01 only in the channel check, take 9 only held out")
    args = ap.parse_args(argv)
    import os

    from threadpoolctl import threadpool_limits

    threadpool_limits(int(os.environ.get("NSA_THREADS", "1")))
    t0 = time.time()
    names = args.variants.split(",")
    variants = {f: shipped(f) for f in names}
    print(f"banks ready in {time.time() - t0:.0f} s")
    out: dict[str, Any] = {}
    only = set(args.only.split(","))
    if "gain" in only:
        rows = gain_rows(variants)
        summary = [{"floors": f, "mean_marker_rms_diff_mm": float(np.mean([r["marker_rms_diff_mm"] for r in rows
                                                                          if r["floors"] == f])),
                    "max_marker_rms_diff_mm": float(np.max([r["marker_rms_diff_mm"] for r in rows if r["floors"] == f])),
                    "action_changes": sum(not r["same_actions"] for r in rows if r["floors"] == f)} for f in names]
        out["gain"] = report("floors_gain", summary, {"per_take": rows})
    if "heldout" in only:
        rows = heldout_rows(variants, HELDOUT_TAKES[:1] if args.quick else HELDOUT_TAKES)
        summary = [{"floors": f, "clips": sum(r["floors"] == f for r in rows),
                    "correct": sum(r["correct"] for r in rows if r["floors"] == f),
                    "accuracy": float(np.mean([r["correct"] for r in rows if r["floors"] == f])),
                    "events_lost_vs_first": lost_events(rows, names[0], f)} for f in names]
        out["heldout"] = report("floors_heldout", summary, {"per_take": rows})
    if "channel" in only:
        rows = channel_rows(variants, args.quick)
        out["channel"] = report("floors_channel", [{k: v for k, v in r.items() if k != "per_copy"} for r in rows],
                                {"per_copy": {r["floors"]: r["per_copy"] for r in rows}})
    print(f"total {time.time() - t0:.0f} s")
    return out


if __name__ == "__main__":
    main()
