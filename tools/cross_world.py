"""Which voice world, trained on, generalises across synthesisers (issue 9; no real data read).

For each training world N (``--train``): the shipped recipe of the default classifier
(``train_bank_classifier``'s: world N speakers 1-120 seed 0 + the default bank's corpus takes,
no augmentation, argmax; ``tools/cross_synth.py``'s ``RecipeModel`` with no recipe), tested on
held-out speakers 201-260 (seed 0) of every world in ``--test`` and on the corpus generator's
unseen performers P09-P16 (``cross_synth.unseen_corpus``). The statistic and the choice are
``select``'s, pre-registered in docs/results/cross_synth.md ("Session 21: W, across worlds"):
per N the minimum over the test sets other than its own world (the own world is in-distribution,
its ``dev``), the highest minimum chosen (ties within 0.01 to the earlier world), qualified only
when it is not the shipped world, beats the shipped world's minimum by >= 0.02 and keeps dev >= 0.80.

    .venv/bin/python tools/cross_world.py [--train 4,7,8,9] [--test 4,5,6,7,8,9] [--held-out 60] [--world-only]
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
sys.path.insert(0, str(ROOT / "tools"))

CORPUS = "corpus P09-P16"
TIE, MARGIN, MIN_DEV = 0.01, 0.02, 0.80


def select(acc: dict[int, dict[str, float]], shipped: int = 4) -> dict[str, Any]:
    """The pre-registered choice on ``acc`` (training world -> test set name -> accuracy; world
    test sets are named ``"world <v>"``): per world its minimum and mean over the sets other than
    its own, its ``dev`` (its own set); the highest minimum wins, ties within ``TIE`` going to
    the earliest world (``shipped`` first, then ascending); the winner qualifies only when it is
    not ``shipped``, its minimum beats ``shipped``'s by >= ``MARGIN`` and its dev >= ``MIN_DEV``."""
    if shipped not in acc:
        raise ValueError(f"select: the shipped world {shipped} is not among the trained ones {sorted(acc)}")
    per: dict[int, dict[str, float]] = {}
    for n, row in acc.items():
        own = f"world {n}"
        if own not in row:
            raise ValueError(f"select: training world {n} has no test set {own!r} (its dev)")
        others = [a for s, a in row.items() if s != own]
        if not others:
            raise ValueError(f"select: training world {n} has no test set but its own")
        per[n] = {"min": float(min(others)), "mean": float(np.mean(others)), "dev": float(row[own])}
    order = [shipped] + sorted(n for n in acc if n != shipped)
    best = max(p["min"] for p in per.values())
    chosen = next(n for n in order if per[n]["min"] >= best - TIE)
    qualified = (chosen != shipped and per[chosen]["min"] >= per[shipped]["min"] + MARGIN
                 and per[chosen]["dev"] >= MIN_DEV)
    return {"per_world": {str(n): p for n, p in per.items()}, "chosen": chosen, "qualified": bool(qualified)}


def run(train: tuple[int, ...], test: tuple[int, ...], held: int, jobs: int,
        world_only: bool = False) -> dict[str, Any]:
    """``select``'s accuracies and their confusions; ``world_only``: without the bank's takes in
    training (a diagnostic, not the shipped recipe: it keeps the corpus performers unseen in kind)."""
    from cross_synth import HELD_FIRST, RecipeModel, unseen_corpus

    from nsa.hmm.bank_classifier import bank_actions, bank_takes, cached_world_clips
    from nsa.hmm.train import default_bank

    bank = default_bank()
    acts = bank_actions(bank)
    takes: tuple[list[np.ndarray], list[str], list[str]] = ([], [], []) if world_only else bank_takes(bank)
    sets = {f"world {v}": cached_world_clips(acts, bank.sr, bank.fps, bank.features, held, jobs, 0, HELD_FIRST,
                                             version=v)[:2] for v in test}
    sets[CORPUS] = unseen_corpus(bank, acts, jobs)[:2]
    acc: dict[int, dict[str, float]] = {}
    confusion: dict[str, Any] = {}
    n_train: dict[str, int] = {}
    for n in train:
        X, y, g = cached_world_clips(acts, bank.sr, bank.fps, bank.features, 120, jobs, 0, version=n)
        m = RecipeModel(bank.fps).fit(X + takes[0], y + takes[1], g + takes[2])
        n_train[str(n)] = len(y) + len(takes[1])
        scored = {s: m.score(*xy) for s, xy in sets.items()}
        acc[n] = {s: a for s, (a, _) in scored.items()}
        confusion[str(n)] = {s: c for s, (_, c) in scored.items()}
        print(f"train world {n}: " + " ".join(f"{s} {a:.3f}" for s, a in acc[n].items()), flush=True)
    return {"accuracy": {str(n): r for n, r in acc.items()}, "confusion": confusion, "selection": select(acc),
            "clips": {s: len(xy[1]) for s, xy in sets.items()}, "held_out_speakers": held,
            "train_clips": n_train, "world_only": world_only}


def markdown(res: dict[str, Any]) -> str:
    acc, per = res["accuracy"], res["selection"]["per_world"]
    cols = list(next(iter(acc.values())))
    lines = ["| train world | " + " | ".join(cols) + " | min (others) | mean (others) | dev (own) |",
             "|" + " --- |" * (len(cols) + 4)]
    for n, row in acc.items():
        cells = [f"({a:.3f})" if s == f"world {n}" else f"{a:.3f}" for s, a in row.items()]
        p = per[n]
        lines.append(f"| {n} | " + " | ".join(cells) + f" | {p['min']:.3f} | {p['mean']:.3f} | {p['dev']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", default="4,7,8,9")
    ap.add_argument("--test", default="4,5,6,7,8,9")
    ap.add_argument("--held-out", type=int, default=60)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--world-only", action="store_true",
                    help="diagnostic: train on the world alone (not the shipped recipe; not a candidate)")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "cross_world.json"))
    args = ap.parse_args(argv)
    from nsa.corpus.versions import WORLD_VERSIONS
    from nsa.io.atomic import write_text
    from nsa.parallel import bound_thread_pools

    train, test = (tuple(int(v) for v in s.split(",")) for s in (args.train, args.test))
    bad = sorted(set(train + test) - set(WORLD_VERSIONS))
    if bad:
        ap.error(f"world versions {bad}: expected among {WORLD_VERSIONS}")
    if not set(train) <= set(test):
        ap.error(f"--train {args.train}: every training world needs its own test set (its dev) in --test")
    bound_thread_pools()
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    res = run(train, test, args.held_out, args.jobs, args.world_only)
    res.update({"machine": f"{platform.machine()} {os.cpu_count()} cores, shared",
                "seconds": time.perf_counter() - t0, "load_average": {"start": load0, "end": os.getloadavg()}})
    print(markdown(res))
    print(json.dumps(res["selection"], indent=1))
    write_text(Path(args.out), json.dumps(res, indent=1) + "\n")
    print("wrote", args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
