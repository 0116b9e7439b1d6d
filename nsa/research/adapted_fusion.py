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
from nsa.live.choose import FUSION_WEIGHTS, best_per_frame, fit_fusion, fuse
from nsa.markers import ACTIONS
from nsa.research.action_expert import ActionExpert
from nsa.research.bank_block import THIRDS, BlockStacking, posteriorgram, posteriorgram_block
from nsa.research.classifier_cv import LabelledSet, _folds, _ordered, _scores
from nsa.research.fusion_stacking import BANK_SCORES, fit_stacking


def _adapted_scores(bank: Any, data: LabelledSet, adapt_on: np.ndarray, test: np.ndarray,
                    labels: list[str], bank_X: Sequence[np.ndarray] | None = None,
                    block: bool = False, bias: bool = False,
                    expert: bool = False) -> tuple[np.ndarray, list[dict[str, float]], np.ndarray | None, list[dict[str, float]]]:
    """For the clips ``test``: the log-posteriors of a four-action classifier trained on the clips
    ``adapt_on`` (as the adapted bank's default classifier is, no confidence floor), the
    log-likelihood under every model of ``bank`` adapted (MAP, ``nsa adapt``) to the same clips
    (``bank_X``: the clips as the bank sees them, default ``data.X``) and, with ``block``, the
    adapted bank's posteriorgram block of each (``nsa.research.bank_block``; else None). With
    ``bias``, the bank adapts and scores through per-clip offsets (``nsa.research.speaker_bias``).
    With ``expert``, last: the per-action scores of an ``ActionExpert`` fitted to the same clips as
    the bank sees them (``nsa.research.action_expert``; else empty dicts)."""
    from nsa.hmm.adapt import adapt_bank_features
    from nsa.research.speaker_bias import bias_adapted_bank, bias_scores

    BX = data.X if bank_X is None else bank_X
    adapted = (bias_adapted_bank if bias else adapt_bank_features)(bank, [(BX[i], str(data.y[i])) for i in adapt_on])
    clf = ActionClassifier(features=default_features(), max_false_reject=0.0).fit(
        [data.X[i] for i in adapt_on], list(data.y[adapt_on]), list(data.groups[adapt_on]))
    blocks = (np.array([posteriorgram_block(posteriorgram(adapted, BX[i], labels)) for i in test])
              if block else None)
    ex = ActionExpert().fit(bank, [(BX[i], str(data.y[i])) for i in adapt_on]) if expert else None
    return (np.array([_ordered(clf, clf.log_proba(data.X[i]), labels) for i in test]),
            [{n: float(v) for n, v in (bias_scores(adapted, BX[i]) if bias else adapted.score(BX[i])).items()}
             for i in test], blocks, [dict(ex.scores(BX[i])) if ex is not None else {} for i in test])


def _per_action(entries: Any, scores: Sequence[dict[str, float]]) -> list[dict[str, float]]:
    """Per clip, the best raw log-likelihood among each action's models (``choose.per_action``)."""
    return [best_per_frame(entries, s, 1) for s in scores]


def complementarity(y: np.ndarray, clf_lp: np.ndarray, other: np.ndarray, labels: list[str]) -> dict[str, Any]:
    """What a fusion of the classifier (log-posteriors ``clf_lp`` over ``labels``) with another
    expert (its choices ``other``) could at most gain, per test fold: the classifier's errors, how
    many of them the other gets right, how many clips the other gets wrong that the classifier
    gets right, the accuracy of "either right" (an oracle's ceiling), and the median log-posterior
    margin, in nats, of the classifier's wrong choice over the true action on its errors (what
    the other's evidence must outweigh to correct one)."""
    pred = np.array(labels, dtype=object)[clf_lp.argmax(1)]
    wrong = pred != y
    right_other = other == y
    truth = np.array([labels.index(str(c)) for c in y])
    margins = clf_lp.max(1)[wrong] - np.maximum(clf_lp[np.arange(len(y)), truth], -50.0)[wrong]
    return {"classifier_errors": int(wrong.sum()), "other_right_on_them": int((wrong & right_other).sum()),
            "other_wrong_where_classifier_right": int((~wrong & ~right_other).sum()),
            "either_right": float(np.mean(~wrong | right_other)),
            "median_error_margin_nats": float(np.median(margins)) if wrong.any() else 0.0}


def two_folds(data: LabelledSet) -> list[tuple[np.ndarray, np.ndarray]]:
    """(adaptation clips, test clips) of the two speaker-disjoint folds of the target clips:
    speakers sorted, every other one to fold 0 (as tools/real_voices.py)."""
    tgt = np.flatnonzero(np.isin(data.y, ACTIONS))
    first = set(sorted(set(data.groups[tgt].tolist()))[::2])
    in_first = np.array([g in first for g in data.groups[tgt]])
    return [(tgt[in_first == (k == 0)], tgt[in_first != (k == 0)]) for k in (0, 1)]


def within_fold(data: LabelledSet, k: int) -> LabelledSet:
    """Only the clips of adaptation fold ``k`` of ``two_folds``: the protocol run on them splits them
    into their own two speaker-disjoint halves, so a variant can be chosen without the test folds."""
    keep = two_folds(data)[k][0]
    return LabelledSet([data.X[i] for i in keep], data.y[keep], data.source[keep], data.groups[keep])


# What ``adapted_fusion`` can compute besides the classifier and the bank alone (``methods``).
# ``block_default`` / ``block_adapted``: ``BlockStacking`` of the posteriorgram block of the
# default (unadapted) or the adapted bank, one result per ``block_l2`` (key ``block_<src>_l2_<l2>``).
# ``stacked_expert``: ``fit_stacking`` of the pooled per-action HMMs' scores (``nsa.research.action_expert``),
# with the expert alone as a diagnostic (key ``expert``). ``stacked_mix`` / ``stacked_expert_mix``: ``stacked`` /
# ``stacked_expert`` with the classifier's posterior mixed with the uniform one first (``MIX``; fusion_stacking.mixed).
METHODS = ("fused_learned", "fused_fixed", "stacked", "stacked_max", "stacked_absolute", "block_default",
           "block_adapted", "stacked_expert", "stacked_mix", "stacked_expert_mix")
MIX = 0.1  # about the real classifier's error rate (1 - 0.87), not tuned
BLOCK_L2 = (1.0, 10.0)


def adapted_fusion(bank: Any, data: LabelledSet, inner_folds: int = 3, seed: int = 0,
                   weights: Sequence[float] = FUSION_WEIGHTS, normalise: str = "none",
                   methods: Sequence[str] = METHODS[:5], block_l2: Sequence[float] = BLOCK_L2) -> dict[str, Any]:
    """The classifier fused with an adapted bank against the classifier alone, after ``nsa adapt``.

    Two speaker-disjoint folds of the target clips (``two_folds``): the bank is adapted to one
    fold's labelled clips and a classifier trained on them; both score the other fold. Whatever
    the fusions learn is learned on the adaptation fold alone, from out-of-fold scores: inner
    speaker-disjoint folds of it, each adapting the bank and training the classifier on the rest
    of the fold; the test fold is touched once. ``methods`` (``METHODS``) picks the fusions
    computed: ``fused_learned``, the one-weight fusion (``fit_fusion``: bank temperature, weight
    among ``weights``) of the best model per action, and ``fused_fixed``, its every fixed weight on
    the test fold (not chosen); ``stacked`` (``nsa.research.fusion_stacking.fit_stacking``) of the
    performer-normalised bank scores; ``stacked_max``, the same of the best model per action;
    ``stacked_absolute``, the prior on the bank's absolute weight; ``block_default`` /
    ``block_adapted`` (``nsa.research.bank_block``); ``stacked_expert``, the same stacking of one
    pooled HMM per action (``nsa.research.action_expert``). The classifier alone and the bank alone with
    either score are always there. ``normalise`` ("none", "mean", "cmvn"): the bank adapts to and
    scores clips speaker-normalised so (``nsa.hmm.adapt.speaker_normalised``; the classifier
    sees the clips as they are); "bias": through per-clip offsets estimated against the models
    (``nsa.research.speaker_bias``)."""
    unknown = set(methods) - set(METHODS)
    if unknown:
        raise ValueError(f"unknown methods {sorted(unknown)}; expected some of {METHODS}")
    labels = [a for a in ACTIONS if a in set(data.y[np.isin(data.y, ACTIONS)])]
    entries = bank.entries
    bank_X = None
    bias = normalise == "bias"
    if normalise not in ("none", "bias"):
        from nsa.hmm.adapt import reference_cepstra, speaker_normalised

        ref = reference_cepstra(bank)
        bank_X = [speaker_normalised(A, ref, normalise) for A in data.X]
    adapted_block = "block_adapted" in methods
    expert = "stacked_expert" in methods or "stacked_expert_mix" in methods
    default_block: dict[int, np.ndarray] = {}
    if "block_default" in methods:
        default_block = {int(i): posteriorgram_block(posteriorgram(bank, data.X[i], labels))
                         for i in np.flatnonzero(np.isin(data.y, labels))}
    rows: list[dict[str, Any]] = []
    for k, (adapt_on, test) in enumerate(two_folds(data)):
        t0 = time.perf_counter()
        inner_lp = np.zeros((len(adapt_on), len(labels)))
        inner_sc: list[dict[str, float]] = [{} for _ in adapt_on]
        inner_blk = np.zeros((len(adapt_on), len(labels) * (THIRDS + 1)))
        inner_ex: list[dict[str, float]] = [{} for _ in adapt_on]
        for tr, te in _folds(data.y[adapt_on], data.groups[adapt_on], inner_folds, seed):
            lp, sc, blk, exs = _adapted_scores(bank, data, adapt_on[tr], adapt_on[te], labels, bank_X, adapted_block,
                                               bias, expert)
            inner_lp[te] = lp
            if blk is not None:
                inner_blk[te] = blk
            for j, d, e in zip(te, sc, exs):
                inner_sc[j], inner_ex[j] = d, e
        nf_in = [len(data.X[i]) for i in adapt_on]
        y_in = data.y[adapt_on]
        lp, sc, blk, ex = _adapted_scores(bank, data, adapt_on, test, labels, bank_X, adapted_block, bias, expert)
        ll = _per_action(entries, sc)
        yt, nf = data.y[test], [len(data.X[i]) for i in test]

        def bank_alone(kind: str) -> np.ndarray:
            return np.array([max(d, key=d.__getitem__) for d in
                             (BANK_SCORES[kind](entries, sc[j], nf[j]) for j in range(len(test)))], dtype=object)

        row: dict[str, Any] = {"fold": k, "adapt_clips": len(adapt_on), "test_clips": len(test),
                               "classifier": _scores(yt, np.array(labels, dtype=object)[lp.argmax(1)], labels),
                               "bank": _scores(yt, bank_alone("max"), labels),
                               "bank_performer": _scores(yt, bank_alone("performer"), labels),
                               "inner_accuracy": {"classifier": float(np.mean(np.array(labels)[inner_lp.argmax(1)] == y_in))}}
        if "fused_learned" in methods or "fused_fixed" in methods:
            temp, w = fit_fusion(inner_lp, _per_action(entries, inner_sc), nf_in, y_in, labels, weights)
            pred = lambda ww, tt: np.array([labels[int(np.argmax(fuse(labels, lp[j], ll[j], nf[j], ww, tt)))]  # noqa: E731
                                            for j in range(len(test))], dtype=object)
            row.update({"bank_temperature": temp, "weight": w})
            if "fused_learned" in methods:
                row["fused_learned"] = _scores(yt, pred(w, temp), labels)
            if "fused_fixed" in methods:
                row["fused_fixed"] = {f"{ww:g}": _scores(yt, pred(ww, temp), labels)["accuracy"] for ww in weights}
        kinds = {"stacked": ("performer", "relative", 0.0), "stacked_max": ("max", "relative", 0.0),
                 "stacked_absolute": ("performer", "absolute", 0.0), "stacked_mix": ("performer", "relative", MIX)}
        stackings = {}
        for key, (kind, prior, mix) in kinds.items():
            if key not in methods:
                continue
            fn = BANK_SCORES[kind]
            st = fit_stacking(labels, inner_lp, [fn(entries, d, n) for d, n in zip(inner_sc, nf_in)], list(y_in),
                              kind, prior=prior, mix=mix)
            stackings[STACKING_OF[key]] = st.to_dict()
            row[key] = _scores(yt, np.array([labels[int(np.argmax(st.log_proba(lp[j], fn(entries, sc[j], nf[j]))))]
                                             for j in range(len(test))], dtype=object), labels)
        if expert:
            row["expert"] = _scores(yt, np.array([max(d, key=d.__getitem__) for d in ex], dtype=object), labels)
        for key, mix in (("stacked_expert", 0.0), ("stacked_expert_mix", MIX)):
            if key not in methods:
                continue
            st = fit_stacking(labels, inner_lp, inner_ex, list(y_in), "expert", mix=mix)
            stackings[STACKING_OF[key]] = st.to_dict()
            row[key] = _scores(yt, np.array([labels[int(np.argmax(st.log_proba(lp[j], ex[j])))]
                                             for j in range(len(test))], dtype=object), labels)
        if stackings:
            row["stacking"] = stackings
        alone = {"bank": bank_alone("max"), "bank_performer": bank_alone("performer")}
        if expert:
            alone["expert"] = np.array([max(d, key=d.__getitem__) for d in ex], dtype=object)
        row["complementarity"] = {key: complementarity(yt, lp, pr, labels) for key, pr in alone.items()}
        blocks = {"block_default": (np.array([default_block[int(i)] for i in adapt_on]) if default_block else None,
                                    np.array([default_block[int(i)] for i in test]) if default_block else None),
                  "block_adapted": (inner_blk, blk)}
        yi_in = [labels.index(str(c)) for c in y_in]
        for key, (F_in, F_te) in blocks.items():
            if key not in methods or F_in is None or F_te is None:
                continue
            for l2 in block_l2:
                bs = BlockStacking(l2).fit(inner_lp, F_in, yi_in)
                row[f"{key}_l2_{l2:g}"] = _scores(yt, np.array([labels[int(np.argmax(bs.log_proba(lp[j], F_te[j])))]
                                                                for j in range(len(test))], dtype=object), labels)
        row["seconds"] = time.perf_counter() - t0
        rows.append(row)
    keys = [key for key, v in rows[0].items() if isinstance(v, dict) and "accuracy" in v]
    return {"folds": rows, "inner_folds": inner_folds, "seed": seed, "normalise": normalise,
            "methods": list(methods), **{key: float(np.mean([r[key]["accuracy"] for r in rows])) for key in keys}}


COLUMNS = {"classifier": "classifier alone", "bank": "bank alone: max", "bank_performer": "bank alone: performer",
           "fused_learned": "one weight (T, w)", "stacked": "stacked, performer (alpha, w)",
           "stacked_max": "stacked, max (alpha, w)", "stacked_absolute": "stacked, performer, absolute prior (alpha, w)",
           "expert": "action expert alone", "stacked_expert": "stacked, action expert (alpha, w)",
           "stacked_mix": "stacked, performer, mixed classifier (alpha, w)",
           "stacked_expert_mix": "stacked, action expert, mixed classifier (alpha, w)"}
STACKING_OF = {"stacked": "performer", "stacked_max": "max", "stacked_absolute": "performer_absolute",
               "stacked_expert": "expert", "stacked_mix": "performer_mix", "stacked_expert_mix": "expert_mix"}


def _column(key: str) -> str:
    if key in COLUMNS:
        return COLUMNS[key]
    src, _, l2 = key.removeprefix("block_").partition("_l2_")
    return f"posteriorgram block, {src} bank (l2 {l2})"


def adapted_fusion_markdown(af: dict[str, Any], method: str = "stacked") -> list[str]:
    """The fusion-after-adapt section of a report (``adapted_fusion``): every accuracy it holds,
    per fold and on the mean, and ``method``'s gain over the classifier alone."""
    gain = af[method] - af["classifier"]
    folds = af["folds"]
    keys = [k for k, v in folds[0].items() if isinstance(v, dict) and "accuracy" in v]
    weights = list(folds[0].get("fused_fixed", {}))

    def cell(r: dict[str, Any], key: str) -> str:
        text = f"{r[key]['accuracy']:.3f}"
        if key == "fused_learned":
            text += f" ({r['bank_temperature']:.3g}, {r['weight']:g})"
        elif key in STACKING_OF and STACKING_OF[key] in r.get("stacking", {}):
            p = r["stacking"][STACKING_OF[key]]
            text += f" ({p['alpha']:.2f}, {p['weight']:.2f})"
        return f"**{text}**" if key == method else text

    lines = ["", "## Fusion after `nsa adapt` (issue 9: fused >= classifier alone + 3 points)", "",
             "Two speaker-disjoint folds of the target clips (speakers sorted, every other one to fold 0). "
             "Per fold: the default bank adapted (`nsa adapt`'s MAP) to one fold's labelled clips and a "
             "four-action classifier trained on them; both score the other fold (whole clips). "
             + ("The bank adapts to and scores each clip minus its own offset, estimated against the models "
                "(`nsa.research.speaker_bias`). " if af.get("normalise") == "bias" else
                f"The bank adapts to and scores speaker-normalised clips (`nsa.hmm.adapt.speaker_normalised`, "
                f"`{af['normalise']}`). " if af.get("normalise", "none") != "none" else "The bank sees the clips as they are. ")
             + "Everything a fusion learns is learned on the adaptation fold alone "
             f"({af['inner_folds']} inner speaker-disjoint folds, each adapting the bank anew); the test fold "
             "is scored once. Bank scores: *max*, the best model of each action (per frame); *performer*, per "
             "performer the posterior of each action among its own four models, averaged over performers "
             "(`nsa.research.fusion_stacking`). Fusions: *one weight* (`fit_fusion`: bank temperature T and weight w on max); "
             "*stacked* (`fit_stacking`: z = alpha (log p_clf + w (s_bank + b)), L2 toward the classifier alone on "
             "alpha - 1, w and b; *absolute*: the prior on alpha w instead of w); *posteriorgram block* "
             "(`nsa.research.bank_block.BlockStacking`: z = alpha log p_clf + W f + b, f the per-frame "
             "performer-normalised action posteriors of the default or the adapted bank summarised per clip); "
             "*action expert* (`nsa.research.action_expert`): per action one pooled audio HMM, MAP-EM on all that "
             "action's adaptation clips (as the bank sees them) with the bank's best-fitting model of it as the "
             "prior, scored per frame, and stacked as above.", "",
             "| fold | adapt / test clips | " + " | ".join(_column(k) for k in keys) + " | "
             + "".join(f"fixed w={w} | " for w in weights),
             "| --- | --- |" + " --- |" * (len(keys) + len(weights))]
    for r in folds:
        lines.append(f"| {r['fold']} | {r['adapt_clips']} / {r['test_clips']} | "
                     + " | ".join(cell(r, k) for k in keys) + " | "
                     + "".join(f"{r['fused_fixed'][w]:.3f} | " for w in weights))
    lines += ["| mean | | " + " | ".join(f"**{af[k]:.3f}**" if k == method else f"{af[k]:.3f}" for k in keys) + " | "
              + "".join(f"{np.mean([r['fused_fixed'][w] for r in folds]):.3f} | " for w in weights),
              "", f"{_column(method)} against the classifier alone: {100 * gain:+.1f} points "
              f"(target +3: {'met' if gain >= 0.03 else 'not met'})."
              + (" The fixed-weight columns are not chosen on anything; they show what a weight could do on "
                 "each test fold." if weights else "")]
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m nsa.research.adapted_fusion ../shared/data/nonverbal --out docs/results/adapted_fusion``."""
    from nsa.hmm.bank import Bank
    from nsa.hmm.train import default_bank
    from nsa.io.atomic import write_text
    from nsa.parallel import bound_thread_pools

    bound_thread_pools()  # as the CLI runs (the real run: 647 s with the default pool, 47 s with one thread)
    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("dir")
    p.add_argument("--out", required=True, help="report path without suffix (.md and .json are written)")
    p.add_argument("--bank", default="default", help="a bank file, or 'default'")
    p.add_argument("--seed", type=int, default=0, help="seed of the inner folds")
    p.add_argument("--inner-folds", type=int, default=3, help="speaker-disjoint inner folds of each adaptation fold")
    p.add_argument("--normalise", nargs="+", default=["mean", "none", "cmvn"], choices=("none", "mean", "cmvn", "bias"),
                   help="per-clip speaker normalisation of what the bank sees (nsa.hmm.adapt.speaker_normalised); "
                        "the first is the method (JSON key adapted_fusion), every one is in variants")
    p.add_argument("--methods", nargs="+", default=list(METHODS[:5]), choices=METHODS,
                   help="the fusions computed (every one is measured: list them all in the results)")
    p.add_argument("--method", default="stacked", help="the key whose gain over the classifier alone is reported")
    p.add_argument("--within-fold", type=int, choices=(0, 1), default=None,
                   help="run the whole protocol on adaptation fold K's clips only (its own two speaker-disjoint "
                        "halves): a choice among variants that never touches the outer test folds")
    args = p.parse_args(argv)
    t0 = time.time()
    data = LabelledSet.load(args.dir)
    if args.within_fold is not None:
        data = within_fold(data, args.within_fold)
    bank = default_bank() if args.bank == "default" else Bank.load(args.bank)
    variants = {how: adapted_fusion(bank, data, args.inner_folds, args.seed, normalise=how, methods=args.methods)
                for how in args.normalise}
    report: dict[str, Any] = {"machine": f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
                              "load": " ".join(f"{x:.1f}" for x in os.getloadavg()),
                              "command": " ".join(sys.argv), "within_fold": args.within_fold,
                              "adapted_fusion": variants[args.normalise[0]],
                              "variants": variants, "wall_s": time.time() - t0}
    out = Path(args.out)
    write_text(out.with_suffix(".json"), json.dumps(report, indent=1, default=float))
    text = [f"# Fusion after `nsa adapt`: every variant measured (`{report['command']}`)", "",
            f"Machine: {report['machine']}, load average at the end {report['load']}, {report['wall_s']:.0f} s. "
            f"The method is the first (`{args.normalise[0]}`); the others are the variants measured beside it."]
    for how, af in variants.items():
        text += ["", f"## Speaker normalisation `{how}`"] + adapted_fusion_markdown(af, args.method)[2:]
    write_text(out.with_suffix(".md"), "\n".join(text) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
