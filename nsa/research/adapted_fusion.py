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
from nsa.live.choose import FUSION_WEIGHTS, fit_fusion, fuse
from nsa.live.fusion import BANK_SCORES, Stacking, best_per_frame, fit_stacking, performer_normalised
from nsa.markers import ACTIONS
from nsa.research.classifier_cv import LabelledSet, _folds, _ordered, _scores


def _adapted_scores(bank: Any, data: LabelledSet, adapt_on: np.ndarray, test: np.ndarray,
                    labels: list[str], bank_X: Sequence[np.ndarray] | None = None) -> tuple[np.ndarray, list[dict[str, float]]]:
    """For the clips ``test``: the log-posteriors of a four-action classifier trained on the clips
    ``adapt_on`` (as the adapted bank's default classifier is, no confidence floor) and the
    log-likelihood under every model of ``bank`` adapted (MAP, ``nsa adapt``) to the same clips
    (``bank_X``: the clips as the bank sees them, default ``data.X``)."""
    from nsa.hmm.adapt import adapt_bank_features

    BX = data.X if bank_X is None else bank_X
    adapted = adapt_bank_features(bank, [(BX[i], str(data.y[i])) for i in adapt_on])
    clf = ActionClassifier(features=default_features(), max_false_reject=0.0).fit(
        [data.X[i] for i in adapt_on], list(data.y[adapt_on]), list(data.groups[adapt_on]))
    return (np.array([_ordered(clf, clf.log_proba(data.X[i]), labels) for i in test]),
            [{n: float(v) for n, v in adapted.score(BX[i]).items()} for i in test])


def _per_action(entries: Any, scores: Sequence[dict[str, float]]) -> list[dict[str, float]]:
    """Per clip, the best raw log-likelihood among each action's models (``choose.per_action``)."""
    return [best_per_frame(entries, s, 1) for s in scores]


def two_folds(data: LabelledSet) -> list[tuple[np.ndarray, np.ndarray]]:
    """(adaptation clips, test clips) of the two speaker-disjoint folds of the target clips:
    speakers sorted, every other one to fold 0 (as tools/real_voices.py)."""
    tgt = np.flatnonzero(np.isin(data.y, ACTIONS))
    first = set(sorted(set(data.groups[tgt].tolist()))[::2])
    in_first = np.array([g in first for g in data.groups[tgt]])
    return [(tgt[in_first == (k == 0)], tgt[in_first != (k == 0)]) for k in (0, 1)]


def adapted_fusion(bank: Any, data: LabelledSet, inner_folds: int = 3, seed: int = 0,
                   weights: Sequence[float] = FUSION_WEIGHTS, normalise: str = "none") -> dict[str, Any]:
    """The classifier fused with an adapted bank against the classifier alone, after ``nsa adapt``.

    Two speaker-disjoint folds of the target clips (``two_folds``): the bank is adapted to one
    fold's labelled clips and a classifier trained on them; both score the other fold. Whatever
    the fusions learn is learned on the adaptation fold alone, from out-of-fold scores: inner
    speaker-disjoint folds of it, each adapting the bank and training the classifier on the rest
    of the fold; the test fold is touched once. Fusions: ``fused_learned``, the one-weight fusion
    (``fit_fusion``: bank temperature, weight among ``weights``) of the best model per action;
    ``stacked`` (``nsa.live.fusion.fit_stacking``) of the performer-normalised bank scores, the
    method; ``stacked_max``, the same stacking of the best model per action. Also every fixed
    weight of the one-weight fusion on the test fold (not chosen), and the bank alone with either
    score. ``normalise`` ("none", "mean", "cmvn"): the bank adapts to and scores clips
    speaker-normalised so (``nsa.hmm.adapt.speaker_normalised``; the classifier sees the clips
    as they are)."""
    labels = [a for a in ACTIONS if a in set(data.y[np.isin(data.y, ACTIONS)])]
    entries = bank.entries
    bank_X = None
    if normalise != "none":
        from nsa.hmm.adapt import reference_cepstra, speaker_normalised

        ref = reference_cepstra(bank)
        bank_X = [speaker_normalised(A, ref, normalise) for A in data.X]
    rows: list[dict[str, Any]] = []
    for k, (adapt_on, test) in enumerate(two_folds(data)):
        t0 = time.perf_counter()
        inner_lp = np.zeros((len(adapt_on), len(labels)))
        inner_sc: list[dict[str, float]] = [{} for _ in adapt_on]
        for tr, te in _folds(data.y[adapt_on], data.groups[adapt_on], inner_folds, seed):
            lp, sc = _adapted_scores(bank, data, adapt_on[tr], adapt_on[te], labels, bank_X)
            inner_lp[te] = lp
            for j, d in zip(te, sc):
                inner_sc[j] = d
        nf_in = [len(data.X[i]) for i in adapt_on]
        y_in = data.y[adapt_on]
        temp, w = fit_fusion(inner_lp, _per_action(entries, inner_sc), nf_in, y_in, labels, weights)
        stackings = {kind: fit_stacking(labels, inner_lp, [fn(entries, d, n) for d, n in zip(inner_sc, nf_in)],
                                        list(y_in), kind) for kind, fn in BANK_SCORES.items()}
        stackings["performer_absolute"] = fit_stacking(
            labels, inner_lp, [performer_normalised(entries, d, n) for d, n in zip(inner_sc, nf_in)], list(y_in),
            "performer", prior="absolute")
        lp, sc = _adapted_scores(bank, data, adapt_on, test, labels, bank_X)
        ll = _per_action(entries, sc)
        yt, nf = data.y[test], [len(data.X[i]) for i in test]
        pred = lambda ww, tt: np.array([labels[int(np.argmax(fuse(labels, lp[j], ll[j], nf[j], ww, tt)))]  # noqa: E731
                                        for j in range(len(test))], dtype=object)

        def stacked(st: Stacking) -> np.ndarray:
            fn = BANK_SCORES[st.scores]
            return np.array([labels[int(np.argmax(st.log_proba(lp[j], fn(entries, sc[j], nf[j]))))]
                             for j in range(len(test))], dtype=object)

        def bank_alone(kind: str) -> np.ndarray:
            return np.array([max(d, key=d.__getitem__) for d in
                             (BANK_SCORES[kind](entries, sc[j], nf[j]) for j in range(len(test)))], dtype=object)

        rows.append({"fold": k, "adapt_clips": len(adapt_on), "test_clips": len(test),
                     "bank_temperature": temp, "weight": w, "seconds": time.perf_counter() - t0,
                     "classifier": _scores(yt, pred(0.0, temp), labels),
                     "bank": _scores(yt, bank_alone("max"), labels),
                     "bank_performer": _scores(yt, bank_alone("performer"), labels),
                     "fused_learned": _scores(yt, pred(w, temp), labels),
                     "fused_fixed": {f"{ww:g}": _scores(yt, pred(ww, temp), labels)["accuracy"] for ww in weights},
                     "stacked": _scores(yt, stacked(stackings["performer"]), labels),
                     "stacked_max": _scores(yt, stacked(stackings["max"]), labels),
                     "stacked_absolute": _scores(yt, stacked(stackings["performer_absolute"]), labels),
                     "stacking": {kind: st.to_dict() for kind, st in stackings.items()},
                     "inner_accuracy": {"classifier": float(np.mean(np.array(labels)[inner_lp.argmax(1)] == y_in))}})
    mean = lambda key: float(np.mean([r[key]["accuracy"] for r in rows]))  # noqa: E731
    return {"folds": rows, "inner_folds": inner_folds, "seed": seed, "normalise": normalise,
            **{key: mean(key) for key in ("classifier", "bank", "bank_performer", "fused_learned", "stacked",
                                          "stacked_max", "stacked_absolute")}}


def adapted_fusion_markdown(af: dict[str, Any]) -> list[str]:
    """The fusion-after-adapt section of the open-set report (``adapted_fusion``)."""
    gain = af["stacked"] - af["classifier"]
    weights = list(af["folds"][0]["fused_fixed"])

    def st(r: dict[str, Any], key: str, kind: str) -> str:
        p = r["stacking"][kind]
        return f"{r[key]['accuracy']:.3f} ({p['alpha']:.2f}, {p['weight']:.2f})"

    lines = ["", "## Fusion after `nsa adapt` (issue 9: fused >= classifier alone + 3 points)", "",
             "Two speaker-disjoint folds of the target clips (speakers sorted, every other one to fold 0). "
             "Per fold: the default bank adapted (`nsa adapt`'s MAP) to one fold's labelled clips and a "
             "four-action classifier trained on them; both score the other fold (whole clips). "
             + (f"The bank adapts to and scores speaker-normalised clips (`nsa.hmm.adapt.speaker_normalised`, "
                f"`{af['normalise']}`). " if af.get("normalise", "none") != "none" else "The bank sees the clips as they are. ")
             + "Everything a fusion learns is learned on the adaptation fold alone "
             f"({af['inner_folds']} inner speaker-disjoint folds, each adapting the bank anew); the test fold "
             "is scored once. Bank scores: *max*, the best model of each action (per frame); *performer*, per "
             "performer the posterior of each action among its own four models, averaged over performers "
             "(`nsa.live.fusion`). Fusions: *one weight* (`fit_fusion`: bank temperature T and weight w on max, "
             "as before); *stacked* (`fit_stacking`: z = alpha (log p_clf + w (s_bank + b)), L2 toward the "
             "classifier alone on alpha - 1, w and b; *absolute*: the prior on alpha w instead of w).", "",
             "| fold | adapt / test clips | classifier alone | bank alone: max | bank alone: performer "
             "| one weight (T, w) | **stacked, performer** (alpha, w) | stacked, max (alpha, w) "
             "| stacked, performer, absolute prior (alpha, w) | "
             + " | ".join(f"fixed w={w}" for w in weights) + " |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |" + " --- |" * len(weights)]
    for r in af["folds"]:
        lines.append(f"| {r['fold']} | {r['adapt_clips']} / {r['test_clips']} | {r['classifier']['accuracy']:.3f} | "
                     f"{r['bank']['accuracy']:.3f} | {r['bank_performer']['accuracy']:.3f} | "
                     f"{r['fused_learned']['accuracy']:.3f} ({r['bank_temperature']:.3g}, {r['weight']:g}) | "
                     f"**{st(r, 'stacked', 'performer')}** | {st(r, 'stacked_max', 'max')} | "
                     f"{st(r, 'stacked_absolute', 'performer_absolute')} | "
                     + " | ".join(f"{r['fused_fixed'][w]:.3f}" for w in weights) + " |")
    lines += [f"| mean | | {af['classifier']:.3f} | {af['bank']:.3f} | {af['bank_performer']:.3f} | "
              f"{af['fused_learned']:.3f} | **{af['stacked']:.3f}** | {af['stacked_max']:.3f} | "
              f"{af['stacked_absolute']:.3f} | "
              + " | ".join(f"{np.mean([r['fused_fixed'][w] for r in af['folds']]):.3f}" for w in weights) + " |",
              "", f"Stacked (performer) against the classifier alone: {100 * gain:+.1f} points "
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
    p.add_argument("--inner-folds", type=int, default=3, help="speaker-disjoint inner folds of each adaptation fold")
    p.add_argument("--normalise", nargs="+", default=["mean", "none", "cmvn"], choices=("none", "mean", "cmvn"),
                   help="per-clip speaker normalisation of what the bank sees (nsa.hmm.adapt.speaker_normalised); "
                        "the first is the method (JSON key adapted_fusion), every one is in variants")
    args = p.parse_args(argv)
    t0 = time.time()
    data = LabelledSet.load(args.dir)
    bank = default_bank() if args.bank == "default" else Bank.load(args.bank)
    variants = {how: adapted_fusion(bank, data, args.inner_folds, args.seed, normalise=how) for how in args.normalise}
    report: dict[str, Any] = {"machine": f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
                              "load": " ".join(f"{x:.1f}" for x in os.getloadavg()),
                              "command": " ".join(sys.argv), "adapted_fusion": variants[args.normalise[0]],
                              "variants": variants, "wall_s": time.time() - t0}
    out = Path(args.out)
    write_text(out.with_suffix(".json"), json.dumps(report, indent=1, default=float))
    text = [f"# Fusion after `nsa adapt`: every variant measured (`{report['command']}`)", "",
            f"Machine: {report['machine']}, load average at the end {report['load']}, {report['wall_s']:.0f} s. "
            f"The method is the first (`{args.normalise[0]}`); the others are the variants measured beside it."]
    for how, af in variants.items():
        text += ["", f"## Speaker normalisation `{how}`"] + adapted_fusion_markdown(af)[2:]
    write_text(out.with_suffix(".md"), "\n".join(text) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
