"""The default classifier with cut copies of its world training takes (``nsa.corpus.crops``:
live-path prefixes and recording windows; issue 9, real yawns and cries; docs/results/real_voices.md
"Session 23: Y, round 2", rule in /tmp/nsa_coord/Y_crops.md, 00:51 UTC). No real data is read by
``checks``.

``checks``: the pre-registered synthetic checks of the shipped recipe and each of ``--variants``
(``CROP_VARIANTS``), each trained as ``tools/capture_checks.py`` trains (world speakers 1-120 + the
bank's takes, argmax): S1 dev (held-out speakers, whole takes), S2 the corpus generator's unseen
performers P09-P16, S3 a speaker-disjoint 5-fold CV scored on whole clips only (a fold trains on
its training speakers' whole clips and, for a variant, their crops; ``cv_whole``), and for the
record dev on the held-out takes cut as v1 cuts them (one prefix + one window each). Then the
rule's eligibility and selection (``select``).

``as-default VARIANT SCRIPT [ARGS...]``: run SCRIPT (a tool, or ``-m nsa.cli``) with
``DEFAULT_CROPS`` set to VARIANT, so ``default_classifier`` trains and caches (under its own key)
the variant as replay would use it were it the default.

    .venv/bin/python tools/crop_checks.py checks [--variants v1,v2] [--held-out 60] [--first 200]
    .venv/bin/python tools/crop_checks.py as-default v1 tools/open_set_shipped.py --out /tmp/x.json
"""

from __future__ import annotations

import argparse
import json
import runpy
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

RULE_POINTS = 0.01  # each check >= the shipped value - this
TIE_POINTS = 0.01  # cropped-dev accuracies within this: the variant with fewer crops


def cv_whole(whole: tuple[list[np.ndarray], list[str], list[str]],
             crops: tuple[list[np.ndarray], list[str], list[str]], fit: Any, n_folds: int = 5,
             seed: int = 0) -> dict[str, Any]:
    """Speaker-disjoint CV on the ``whole`` clips (``nsa.research.classifier_cv``'s folds): each fold
    trains ``fit(X, y, groups)`` on its training speakers' whole clips plus their ``crops`` and is
    scored on the test speakers' whole clips only."""
    from nsa.research.classifier_cv import _folds

    Xw, yw, gw = whole
    Xc, yc, gc = crops
    g_arr, gc_arr = np.asarray(gw), np.asarray(gc)
    pred = np.empty(len(Xw), dtype=object)
    for train, test in _folds(np.asarray(yw), g_arr, n_folds, seed):
        keep = np.flatnonzero(np.isin(gc_arr, g_arr[train])) if len(gc) else np.array([], dtype=int)
        clf = fit([Xw[i] for i in train] + [Xc[i] for i in keep], [yw[i] for i in train] + [yc[i] for i in keep],
                  [gw[i] for i in train] + [gc[i] for i in keep])
        for i in test:
            pred[i] = clf.predict(Xw[i])[0]
    return {"accuracy": float(np.mean(pred == np.asarray(yw, dtype=object))), "clips": len(Xw),
            "speakers": len(set(gw)), "crops": len(Xc)}


def select(res: dict[str, dict[str, Any]], variants: list[str], crop_counts: dict[str, int]) -> dict[str, Any]:
    """The rule (Y_crops.md): a variant is eligible when S1, S2 and S3 are each >= the shipped value -
    ``RULE_POINTS``; of the eligible, the higher cropped-dev accuracy, within ``TIE_POINTS`` the one
    with fewer crops; None when none is eligible."""
    base = res["shipped"]
    checks = ("S1 dev", "S2 corpus P09-P16", "S3 synthetic CV")
    rule = {v: {k: bool(res[v][k] >= base[k] - RULE_POINTS - 1e-12) for k in checks} for v in variants}
    eligible = [v for v in variants if all(rule[v].values())]
    chosen = None
    if eligible:
        best = max(res[v]["cropped dev (record)"] for v in eligible)
        near = [v for v in eligible if res[v]["cropped dev (record)"] >= best - TIE_POINTS - 1e-12]
        chosen = min(near, key=lambda v: (crop_counts[v], v))
    return {"rule": rule, "eligible": eligible, "chosen": chosen}


def checks(args: argparse.Namespace) -> dict[str, Any]:
    from capture_checks import _fit, confusion
    from cross_synth import unseen_corpus

    from nsa.corpus.crops import CROP_VARIANTS
    from nsa.hmm.bank_classifier import bank_actions, bank_takes, cached_world_clips, cached_world_crops
    from nsa.hmm.train import default_bank

    bank = default_bank()
    acts = bank_actions(bank)
    sr, fps, fe = bank.sr, bank.fps, bank.features
    dev = cached_world_clips(acts, sr, fps, fe, args.held_out, args.jobs, 0, args.first)
    dev_cut = cached_world_crops(acts, sr, fps, fe, CROP_VARIANTS["v1"], args.held_out, args.jobs, 0, args.first)
    corpus = unseen_corpus(bank, acts, args.jobs)
    world = cached_world_clips(acts, sr, fps, fe, n_jobs=args.jobs)
    Xb, yb, gb = bank_takes(bank)
    whole = (world[0] + Xb, world[1] + yb, world[2] + gb)
    variants = [v for v in args.variants.split(",") if v]

    def fit(X: list[np.ndarray], y: list[str], g: list[str]) -> Any:
        return _fit(bank, X, y, g)

    res: dict[str, Any] = {}
    counts: dict[str, int] = {}
    for name in ["shipped", *variants]:
        cuts = (cached_world_crops(acts, sr, fps, fe, CROP_VARIANTS[name], n_jobs=args.jobs) if name != "shipped"
                else ([], [], []))
        counts[name] = len(cuts[0])
        clf = fit(whole[0] + cuts[0], whole[1] + cuts[1], whole[2] + cuts[2])
        row: dict[str, Any] = {"crops": len(cuts[0])}
        for key, (Xt, yt, _) in (("S1 dev", dev), ("S2 corpus P09-P16", corpus), ("cropped dev (record)", dev_cut)):
            pred = [clf.predict(A)[0] for A in Xt]
            row[key] = float(np.mean([a == b for a, b in zip(pred, yt)]))
            row[key + " recall"] = {a: float(np.mean([q == a for q, t in zip(pred, yt) if t == a])) for a in acts}
            if key != "S2 corpus P09-P16":
                row[key + " confusion"] = confusion(list(yt), pred, acts)
        cv = cv_whole(whole, cuts, fit)
        row["S3 synthetic CV"] = cv["accuracy"]
        row["S3 clips"], row["S3 speakers"] = cv["clips"], cv["speakers"]
        res[name] = row
        print(name, json.dumps({k: v for k, v in row.items() if isinstance(v, float | int)}), flush=True)
    res["selection"] = select(res, variants, counts)
    res["cropped dev clips"] = len(dev_cut[0])
    return res


def as_default(variant: str, argv: list[str]) -> None:
    """Run ``argv`` (a script path or ``-m module``, then its arguments) with ``DEFAULT_CROPS`` = ``variant``."""
    import nsa.hmm.bank_classifier as bc
    from nsa.corpus.crops import CROP_VARIANTS

    bc.DEFAULT_CROPS = CROP_VARIANTS[variant]
    if argv[0] == "-m":
        sys.argv = [argv[1], *argv[2:]]
        runpy.run_module(argv[1], run_name="__main__", alter_sys=True)
    else:
        sys.argv = list(argv)
        runpy.run_path(argv[0], run_name="__main__")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "as-default":
        from nsa.corpus.crops import CROP_VARIANTS

        if len(argv) < 3 or argv[1] not in CROP_VARIANTS:
            print(f"usage: crop_checks.py as-default {{{','.join(CROP_VARIANTS)}}} SCRIPT [ARGS...]", file=sys.stderr)
            return 2
        as_default(argv[1], argv[2:])
        return 0
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("checks",))
    ap.add_argument("--variants", default="v1,v2")
    ap.add_argument("--held-out", type=int, default=60)
    ap.add_argument("--first", type=int, default=200)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    from nsa.parallel import bound_thread_pools

    from capture_checks import run_and_report

    bound_thread_pools()
    run_and_report(lambda: checks(args), args, {"what": "checks"})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
