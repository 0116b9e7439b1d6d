"""The cough-and-sigh gate (``nsa.nontarget_gate``) on held-out synthetic speakers (no real clip):
each variant of ``VARIANTS`` is trained on the default bank's voice world (speakers 0-119, or 0-239
for round 3's, as ``train_nontarget_gate`` trains it) and attached to the default classifier (its speech gate
kept), then asked about what it never heard, speakers ``--first`` .. ``--first + --speakers - 1``:

* their four action takes in the shipped world and in each of ``--stress-worlds`` (worlds never
  trained on): the share gated per action (the false rejection the gate adds; the speech gate's
  own is reported apart), and what the whole default classifier leaves animated;
* their coughs and sighs (``nsa.corpus.nontarget``) as each of ``--nontarget-worlds`` draws
  speakers and channels: the share not animated (either gate), and the gate's own share;
* record only: ``nsa.corpus.other_sounds``' generated cough, breath and snore families of seed
  ``--seed`` (another generator).

Labels are the default classifier's (``predict``: the speech gate first), as replay asks the gate.
Writes ``docs/results/classifier_nontarget_gate.json``.

Session 23 (docs/results/classifier_open_set.md "Session 23: K"): round 1 ``--variants K1 K2 K3`` (200-259);
round 2 ``--variants L1 L4 --first 300``; round 3 ``--variants M1 M2 --first 600`` (M1 chosen; its variants train
on 240 speakers, so their held-out speakers start above 239).

    .venv/bin/python tools/nontarget_open_set.py [--variants M1 M2] [--first 600] [--speakers 60]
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

# name: (alpha per kind per action, feature set, C); pre-registered in docs/results/classifier_open_set.md
# "Session 23: K" (/tmp/nsa_coord/K_open_set.md)
# name: (alpha, features, C, limits per world (the largest), world speakers trained and calibrated on).
# Round 1 (00:44 UTC, limits over the worlds pooled): K1-K3; round 2 (00:58, limits per world): L1, L4 (L2, L3:
# development only); round 3 (twice the calibration speakers): M1, M2.
VARIANTS: dict[str, tuple[float, str, float, bool, int]] = {
    "K1": (0.005, "clip+speech", 0.1, False, 120), "K2": (0.01, "clip", 0.1, False, 120),
    "K3": (0.01, "clip+speech", 0.1, False, 120),
    "L1": (0.01, "clip", 0.1, True, 120), "L2": (0.02, "clip", 0.1, True, 120), "L3": (0.02, "clip+speech", 0.1, True, 120),
    "L4": (0.01, "clip+speech", 0.1, True, 120),
    "M1": (0.005, "clip+speech", 0.1, True, 240), "M2": (0.005, "clip", 0.1, True, 240)}


def _rates(clf, gate, X: list, y: list, keys: tuple[str, ...]) -> dict:
    """Per key of ``y``: the share ``gate`` gates (asked with the classifier's label) and the share
    the classifier with its speech gate and ``gate`` leaves unanimated."""
    from nsa.markers import ACTIONS

    gated, off = [], []
    for A in X:
        label, _ = clf.predict(A)
        g = label in ACTIONS and gate.gated(A, label) is not None
        gated.append(g)
        off.append(g or label not in ACTIONS)
    ya = np.asarray(y)
    return {"gated": {k: float(np.mean(np.asarray(gated)[ya == k])) for k in keys},
            "not_animated": {k: float(np.mean(np.asarray(off)[ya == k])) for k in keys},
            "n": {k: int(np.sum(ya == k)) for k in keys}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    ap.add_argument("--speakers", type=int, default=60)
    ap.add_argument("--first", type=int, default=200)
    ap.add_argument("--stress-worlds", nargs="*", type=int, default=[5, 6, 9])
    ap.add_argument("--nontarget-worlds", nargs="*", type=int, default=[4, 8])
    ap.add_argument("--seed", type=int, default=7, help="other_sounds' seed for the record-only families")
    ap.add_argument("--n", type=int, default=20, help="other_sounds clips per family")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "classifier_nontarget_gate.json"))
    args = ap.parse_args(argv)
    from nsa.classify import CLIP_FEATURES_VERSION, generated_other
    from nsa.corpus.nontarget import NONTARGET_VERSION, NONTARGETS
    from nsa.hmm.bank_classifier import (
        bank_actions,
        cached_nontarget_clips,
        cached_world_clips,
        default_classifier,
        event_span,
        train_nontarget_gate,
    )
    from nsa.hmm.train import default_bank
    from nsa.io.atomic import write_text
    from nsa.nontarget_gate import NONTARGET_GATE_VERSION
    from nsa.parallel import bound_thread_pools

    bound_thread_pools()
    t0, load0 = time.perf_counter(), os.getloadavg()
    bank = default_bank()
    clf = default_classifier(bank)
    assert clf is not None
    acts = bank_actions(bank)
    worlds = {"4": cached_world_clips(acts, bank.sr, bank.fps, bank.features, args.speakers, first=args.first)[:2]}
    for v in args.stress_worlds:
        worlds[str(v)] = cached_world_clips(acts, bank.sr, bank.fps, bank.features, args.speakers, first=args.first,
                                            version=v)[:2]
    nontargets = {str(v): cached_nontarget_clips(bank.sr, bank.fps, bank.features, args.speakers, first=args.first,
                                                 version=v)[:2] for v in args.nontarget_worlds}
    fams = ("cough", "breath", "snore")
    gen = [(fam, event_span(A)) for fam, A in generated_other(args.n, args.seed, bank.sr, bank.fps, bank.features, fams)]
    res: dict = {"machine": f"{platform.machine()} {os.cpu_count()} cores, shared",
                 "held_out": {"world_speakers": [args.first, args.first + args.speakers - 1],
                              "targets": {w: len(X) for w, (X, _) in worlds.items()},
                              "nontargets": {w: len(X) for w, (X, _) in nontargets.items()},
                              "other_sounds": {"seed": args.seed, "per_family": args.n, "families": list(fams)}},
                 "clip_features": CLIP_FEATURES_VERSION, "nontarget_version": NONTARGET_VERSION,
                 "gate_version": NONTARGET_GATE_VERSION, "variants": {}}
    for name in args.variants:
        alpha, fs, c, by_source, speakers = VARIANTS[name]
        t1 = time.perf_counter()
        gate = train_nontarget_gate(bank, speakers, alpha=alpha, feature_set=fs, c=c, by_source=by_source)
        out: dict[str, Any] = {"alpha": alpha, "feature_set": fs, "c": c, "by_source": by_source, "speakers": speakers,
               "limits": {k: g.limits_ for k, g in gate.gates_.items()},
               "targets": {w: _rates(clf, gate, X, y, acts) for w, (X, y) in worlds.items()},
               "nontargets": {w: _rates(clf, gate, X, y, NONTARGETS) for w, (X, y) in nontargets.items()},
               "other_sounds": _rates(clf, gate, [A for _, A in gen], [f for f, _ in gen], fams),
               "seconds": time.perf_counter() - t1}
        stress = [w for w in worlds if w != "4"]
        out["stress_worst_action"] = max(out["targets"][w]["gated"][a] for w in stress for a in acts) if stress else None
        out["world4_worst_action"] = max(out["targets"]["4"]["gated"].values())
        res["variants"][name] = out
        print(name, json.dumps(out), flush=True)
    res["seconds"] = time.perf_counter() - t0
    res["load_average"] = {"start": load0, "end": os.getloadavg()}
    write_text(Path(args.out), json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
