"""Issue 9's real-voice measurements of the bank side: what the shipped defaults choose on
``../shared/data/nonverbal`` (no real data in training), and after ``nsa adapt`` on a
speaker-disjoint fold. Writes ``docs/results/real_voices_bank.json`` (no per-clip rows: they
would name the recordings).

Each clip is segmented and chosen as ``nsa replay`` does it (``choose_events`` repeats
``nsa.live.replay.synthesize_clip``'s choice without the synthesis; the live detector's settings
from config/live.toml): its action is the first animated event's ("none" when nothing was
animated: wrong), its out-of-distribution fraction the frame-weighted ``ood_fraction`` of its
events. Choices compared:

* ``bank``: the bank's per-action best log-likelihood alone (what replay did with no profile);
* ``default_corpus_bank``: the classifier trained on the synthetic voice world and the bank's
  takes (``nsa.hmm.bank_classifier``, ``nsa.corpus.voice_world``) picking the action, the
  corpus-trained default bank's best model of it synthesising;
* ``default``: the shipped default: that classifier with the default bank's audio MAP-adapted
  to the voice world (``nsa.hmm.world_bank``), as ``nsa replay``/``nsa live`` without
  ``--model`` use it. ``default_classifier_seconds`` / ``world_bank_seconds``: building them
  (0 when cached: ``..._cached``).

Adaptation folds: speakers sorted by id, every other one to fold 0 (as tools/enroll_results.py);
``nsa adapt``'s MAP on one fold's labelled laugh/cry/sneeze/yawn clips, tested on the other.

    .venv/bin/python tools/real_voices.py [--folder ../shared/data/nonverbal] [--no-adapt]
"""

from __future__ import annotations

import argparse
import csv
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


def _clips(folder: Path) -> list[dict[str, str]]:
    with (folder / "manifest.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def choose_events(bank: Any, samples: np.ndarray, classifier: Any, detect: dict) -> tuple[str, float]:
    """What ``nsa.live.replay.synthesize_clip`` chooses for a clip, without synthesising: the first
    animated event's action ("none": nothing animated) and the frame-weighted out-of-distribution
    fraction of its events (replay's ``ood_fraction``)."""
    from nsa.hmm.synth import far_fraction
    from nsa.live.choose import choose_model
    from nsa.live.events import EventDetector, clip_events

    A = bank.audio_features(samples)
    action, frames, far = "none", 0, 0.0
    fps = float(bank.fps)
    for ev in clip_events(samples, bank.sr, fps, A, bank.features, EventDetector(fps=fps, **detect)):
        Ae = A[ev.onset:ev.offset]
        choice = choose_model(bank, Ae, classifier, 0.0)
        animated = choice.model is not None and choice.action not in ("other", "unknown")
        if animated and action == "none":
            action = choice.action
        frames += len(Ae)
        far += len(Ae) * far_fraction(bank.model(choice.model or bank.select(Ae)[0]), Ae)
    return action, far / frames if frames else 0.0


def measure(bank: Any, clips: list[tuple[np.ndarray, str]], classifier: Any, detect: dict) -> dict[str, Any]:
    """Accuracy, mean OOD fraction, recall and guesses over ``clips`` (samples, label)."""
    from nsa.markers import ACTIONS

    got = [(label, *choose_events(bank, x, classifier, detect)) for x, label in clips]
    labels = [g[0] for g in got]
    guesses = (*ACTIONS, "other", "none")
    return {"accuracy": float(np.mean([a == lab for lab, a, _ in got])),
            "confusion": {c: {g: sum(a == g for lab, a, _ in got if lab == c) for g in guesses}
                          for c in ACTIONS if c in labels},
            "ood_fraction": float(np.mean([o for *_, o in got])),
            "recall": {c: float(np.mean([a == c for lab, a, _ in got if lab == c])) for c in ACTIONS if c in labels},
            "predicted": {c: sum(a == c for _, a, _ in got) for c in (*ACTIONS, "other", "none")},
            "clips": len(got)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--folder", default=str(ROOT.parent / "shared" / "data" / "nonverbal"))
    ap.add_argument("--no-adapt", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "real_voices_bank.json"))
    args = ap.parse_args(argv)
    from nsa.hmm.adapt import adapt_bank_features
    from nsa.hmm.bank_classifier import default_classifier
    from nsa.hmm.train import default_bank
    from nsa.io.atomic import write_text
    from nsa.io.audio import load_audio
    from nsa.live.config import LiveConfig
    from nsa.markers import ACTIONS
    from nsa.parallel import bound_thread_pools

    bound_thread_pools()  # as the CLI runs
    folder = Path(args.folder)
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    bank = default_bank()
    from nsa.hmm.bank_classifier import WORLD_SPEAKERS, classifier_path

    from nsa.hmm.world_bank import world_adapted

    cached = classifier_path(bank).is_file()
    tc = time.perf_counter()
    clf = default_classifier(bank)
    clf_s = time.perf_counter() - tc
    tw = time.perf_counter()
    wbank = world_adapted(bank)
    wbank_s = time.perf_counter() - tw
    detect = dict(LiveConfig.load().detect)
    rows = [r for r in _clips(folder) if r["label"] in ACTIONS]
    audio = {r["file"]: load_audio(folder / r["file"], bank.sr).samples for r in rows}
    every = [(audio[r["file"]], r["label"]) for r in rows]
    res: dict[str, Any] = {
        "data": f"{folder.name}: {len(rows)} laugh/cry/sneeze/yawn clips",
        "machine": f"{platform.machine()} {os.cpu_count()} cores, shared",
        "bank": f"default bank, {len(bank)} models, mode {bank.mode}",
        "default_classifier": f"voice world, {WORLD_SPEAKERS} speakers x 1 take per action",
        "default_classifier_seconds": 0.0 if cached else clf_s, "default_classifier_cached": cached,
        "world_bank_seconds": wbank_s,
        "seeds": {"corpus": 0, "bank": 0, "folds": "speakers sorted, every other one"},
        "shipped": {"bank": measure(bank, every, None, detect),
                    "default_corpus_bank": measure(bank, every, clf, detect),
                    "default": measure(wbank, every, clf, detect)}}
    print(json.dumps(res["shipped"], indent=1), flush=True)
    if not args.no_adapt:
        speakers = sorted({r["speaker"] for r in rows})
        first = set(speakers[::2])
        folds = []
        for k in (0, 1):
            train = [r for r in rows if (r["speaker"] in first) == (k == 0)]
            test = [(audio[r["file"]], r["label"]) for r in rows if (r["speaker"] in first) != (k == 0)]
            ta = time.perf_counter()
            feats = [(bank.audio_features(audio[r["file"]]), r["label"]) for r in train]
            adapted = adapt_bank_features(bank, [(A, lab) for A, lab in feats if len(A) >= 3])
            adapt_s = time.perf_counter() - ta
            tc = time.perf_counter()
            aclf = default_classifier(adapted)
            clf_s = time.perf_counter() - tc
            row = {"fold": k, "train_clips": len(train), "test_clips": len(test),
                   "adapt_seconds": adapt_s, "classifier_seconds": clf_s,
                   "before": {"bank": measure(bank, test, None, detect), "default": measure(bank, test, clf, detect)},
                   "after": {"bank": measure(adapted, test, None, detect),
                             "default": measure(adapted, test, aclf, detect)}}
            folds.append(row)
            print(json.dumps(row, indent=1), flush=True)
        res["adapt"] = {"folds": folds,
                        "after": {c: {m: float(np.mean([f["after"][c][m] for f in folds]))
                                      for m in ("accuracy", "ood_fraction")} for c in ("bank", "default")}}
    res["seconds"] = time.perf_counter() - t0
    res["load_average"] = {"start": load0, "end": os.getloadavg()}
    write_text(Path(args.out), json.dumps(res, indent=1) + "\n")
    print("wrote", args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
