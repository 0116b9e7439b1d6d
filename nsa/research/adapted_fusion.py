"""The classifier fused with an adapted bank against the classifier alone, after ``nsa adapt``
(issue 9: fused >= classifier alone + 3 points); the "Fusion after `nsa adapt`" section of
docs/results/classifier_open_set.md (``python -m nsa.research.adapted_fusion DIR --out FILE``).

Every number is out of fold: the test fold's speakers are never adapted to or trained on, and
the bank temperature and the fusion weight are learned on the adaptation fold alone.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nsa.classify import ActionClassifier, default_features
from nsa.live.choose import FUSION_WEIGHTS, bank_action_loglik, fit_fusion, fuse
from nsa.markers import ACTIONS
from nsa.research.classifier_cv import LabelledSet, _folds, _ordered, _scores


def _adapted_scores(bank: Any, data: LabelledSet, adapt_on: np.ndarray, test: np.ndarray,
                    labels: list[str]) -> tuple[np.ndarray, list[dict[str, float]]]:
    """For the clips ``test``: the log-posteriors of a four-action classifier trained on the clips
    ``adapt_on`` (as the adapted bank's default classifier is, no confidence floor) and the
    per-action log-likelihoods of ``bank`` adapted (MAP, ``nsa adapt``) to the same clips."""
    from nsa.hmm.adapt import adapt_bank_features

    adapted = adapt_bank_features(bank, [(data.X[i], str(data.y[i])) for i in adapt_on])
    clf = ActionClassifier(features=default_features(), max_false_reject=0.0).fit(
        [data.X[i] for i in adapt_on], list(data.y[adapt_on]), list(data.groups[adapt_on]))
    return (np.array([_ordered(clf, clf.log_proba(data.X[i]), labels) for i in test]),
            [bank_action_loglik(adapted, data.X[i]) for i in test])


def adapted_fusion(bank: Any, data: LabelledSet, inner_folds: int = 3, seed: int = 0,
                   weights: Sequence[float] = FUSION_WEIGHTS) -> dict[str, Any]:
    """The classifier fused with an adapted bank against the classifier alone, after ``nsa adapt``.

    Two speaker-disjoint folds of the target clips (speakers sorted, every other one to fold 0,
    as tools/real_voices.py): the bank is adapted to one fold's labelled clips and a classifier
    trained on them; both score the other fold. The bank temperature and fusion weight are learned
    on the adaptation fold alone (``fit_fusion`` on out-of-fold scores: inner speaker-disjoint
    folds of it, each adapting the bank and training the classifier on the rest of the fold); the
    test fold is touched once. Also reported: every fixed weight on the test fold (not chosen)."""
    tgt = np.flatnonzero(np.isin(data.y, ACTIONS))
    labels = [a for a in ACTIONS if a in set(data.y[tgt])]
    speakers = sorted(set(data.groups[tgt].tolist()))
    first = set(speakers[::2])
    in_first = np.array([g in first for g in data.groups[tgt]])
    rows: list[dict[str, Any]] = []
    for k in (0, 1):
        adapt_on, test = tgt[in_first == (k == 0)], tgt[in_first != (k == 0)]
        t0 = time.perf_counter()
        inner_lp = np.zeros((len(adapt_on), len(labels)))
        inner_ll: list[dict[str, float]] = [{} for _ in adapt_on]
        for tr, te in _folds(data.y[adapt_on], data.groups[adapt_on], inner_folds, seed):
            lp, ll = _adapted_scores(bank, data, adapt_on[tr], adapt_on[te], labels)
            inner_lp[te] = lp
            for j, d in zip(te, ll):
                inner_ll[j] = d
        nf_in = [len(data.X[i]) for i in adapt_on]
        temp, w = fit_fusion(inner_lp, inner_ll, nf_in, data.y[adapt_on], labels, weights)
        lp, ll = _adapted_scores(bank, data, adapt_on, test, labels)
        yt, nf = data.y[test], [len(data.X[i]) for i in test]
        pred = lambda ww, tt: np.array([labels[int(np.argmax(fuse(labels, lp[j], ll[j], nf[j], ww, tt)))]  # noqa: E731
                                        for j in range(len(test))], dtype=object)
        bank_pred = np.array([max(labels, key=d.__getitem__) for d in ll], dtype=object)
        rows.append({"fold": k, "adapt_clips": len(adapt_on), "test_clips": len(test),
                     "bank_temperature": temp, "weight": w, "seconds": time.perf_counter() - t0,
                     "classifier": _scores(yt, pred(0.0, temp), labels),
                     "bank": _scores(yt, bank_pred, labels),
                     "fused_learned": _scores(yt, pred(w, temp), labels),
                     "fused_fixed": {f"{ww:g}": _scores(yt, pred(ww, temp), labels)["accuracy"] for ww in weights},
                     "inner_accuracy": {"classifier": float(np.mean(np.array(labels)[inner_lp.argmax(1)]
                                                                    == data.y[adapt_on]))}})
    mean = lambda key: float(np.mean([r[key]["accuracy"] for r in rows]))  # noqa: E731
    return {"folds": rows, "classifier": mean("classifier"), "bank": mean("bank"),
            "fused_learned": mean("fused_learned"), "inner_folds": inner_folds, "seed": seed}


def adapted_fusion_markdown(af: dict[str, Any]) -> list[str]:
    """The fusion-after-adapt section of the open-set report (``adapted_fusion``)."""
    gain = af["fused_learned"] - af["classifier"]
    weights = list(af["folds"][0]["fused_fixed"])
    lines = ["", "## Fusion after `nsa adapt` (issue 9: fused >= classifier alone + 3 points)", "",
             "Two speaker-disjoint folds of the 80 target clips (speakers sorted, every other one to fold 0). "
             "Per fold: the default bank adapted (`nsa adapt`'s MAP) to one fold's labelled clips and a "
             "four-action classifier trained on them; both score the other fold (whole clips). The bank "
             f"temperature and the weight are learned on the adaptation fold alone ({af['inner_folds']} inner "
             "speaker-disjoint folds, each adapting the bank anew); the test fold is scored once.", "",
             "| fold | adapt / test clips | classifier alone | adapted bank alone | fused (learned) | learned T, weight | "
             + " | ".join(f"fixed w={w}" for w in weights) + " |",
             "| --- | --- | --- | --- | --- | --- |" + " --- |" * len(weights)]
    for r in af["folds"]:
        lines.append(f"| {r['fold']} | {r['adapt_clips']} / {r['test_clips']} | {r['classifier']['accuracy']:.3f} | "
                     f"{r['bank']['accuracy']:.3f} | {r['fused_learned']['accuracy']:.3f} | "
                     f"{r['bank_temperature']:.3g}, {r['weight']:g} | "
                     + " | ".join(f"{r['fused_fixed'][w]:.3f}" for w in weights) + " |")
    lines += [f"| mean | | {af['classifier']:.3f} | {af['bank']:.3f} | {af['fused_learned']:.3f} | | "
              + " | ".join(f"{np.mean([r['fused_fixed'][w] for r in af['folds']]):.3f}" for w in weights) + " |",
              "", f"Fused (learned) against the classifier alone: {100 * gain:+.1f} points "
              f"(target +3: {'met' if gain >= 0.03 else 'not met'}). The fixed-weight columns are not chosen "
              "on anything; they show what a weight could do on each test fold."]
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m nsa.research.adapted_fusion ../shared/data/nonverbal --out docs/results/adapted_fusion``."""
    from nsa.hmm.bank import Bank
    from nsa.hmm.train import default_bank
    from nsa.io.atomic import write_text

    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("dir")
    p.add_argument("--out", required=True, help="report path without suffix (.md and .json are written)")
    p.add_argument("--bank", default="default", help="a bank file, or 'default'")
    p.add_argument("--seed", type=int, default=0, help="seed of the inner folds")
    args = p.parse_args(argv)
    t0 = time.time()
    data = LabelledSet.load(args.dir)
    bank = default_bank() if args.bank == "default" else Bank.load(args.bank)
    report: dict[str, Any] = {"machine": f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
                              "load": " ".join(f"{x:.1f}" for x in os.getloadavg()),
                              "command": " ".join(sys.argv), "adapted_fusion": adapted_fusion(bank, data, seed=args.seed)}
    report["wall_s"] = time.time() - t0
    out = Path(args.out)
    write_text(out.with_suffix(".json"), json.dumps(report, indent=1, default=float))
    write_text(out.with_suffix(".md"), "\n".join(adapted_fusion_markdown(report["adapted_fusion"])).lstrip() + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
