"""The action classifier's speaker-disjoint cross-validation, alone and fused with a bank, its
calibration, and its open-set rejection; Markdown reports (``nsa detect train --cv N --md FILE``:
docs/results/detect_nonverbal_cv.md; ``python -m nsa.research.classifier_cv``:
docs/results/classifier_open_set.md and .json).

Every number is out of fold: no speaker is in both a training and a test fold, and whatever is
fitted (the classifier, its temperature and confidence floor, the bank's temperature and the
fusion weight) is fitted on the training fold alone (inner folds where held-out scores are needed).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nsa.classify import (CLASSES, ActionClassifier, clip_mfcc, default_features, expected_calibration_error,
                          generated_other, log_softmax, scan_folder, user_other_clips)
from nsa.live.choose import bank_action_loglik, fit_fusion, fuse
from nsa.live.ports import ModelBank
from nsa.markers import ACTIONS

@dataclass
class LabelledSet:
    """MFCCs of a labelled folder's clips with their labels, folder names and speakers."""
    X: list[np.ndarray]
    y: np.ndarray
    source: np.ndarray
    groups: np.ndarray

    @classmethod
    def load(cls, folder: str | Path, sr: int = 48000, fps: float = 60.0,
             other_dirs: Sequence[str | Path] = ()) -> LabelledSet:
        """The clips of a folder-per-label set, then those of each of ``other_dirs`` (a user's
        ``--other`` folders: label ``other``, one speaker per clip)."""
        clips = scan_folder(folder)
        clips += user_other_clips(other_dirs, clips)
        feats = default_features()
        return cls([clip_mfcc(c.path, sr, fps, feats) for c in clips], np.array([c.label for c in clips]),
                   np.array([c.source_label for c in clips]), np.array([c.speaker for c in clips]))


def _scores(y: np.ndarray, pred: np.ndarray, labels: list[str]) -> dict[str, Any]:
    conf = np.array([[int(np.sum((y == a) & (pred == b))) for b in labels] for a in labels])
    per_class = {a: float(conf[i, i] / conf[i].sum()) for i, a in enumerate(labels) if conf[i].sum()}
    return {"accuracy": float(np.mean(pred == y)),
            "balanced_accuracy": float(np.mean(list(per_class.values()))),
            "per_class": per_class, "confusion": conf.tolist()}


def _folds(y: np.ndarray, groups: np.ndarray, n_folds: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    from sklearn.model_selection import StratifiedGroupKFold

    cv = StratifiedGroupKFold(n_splits=n_folds, shuffle=True, random_state=seed)
    out = list(cv.split(np.zeros(len(y)), y, groups))
    for train, test in out:
        assert not set(groups[train]) & set(groups[test])
    return out


# The open-set variants of docs/results/classifier_open_set.md "Session 6" (ActionClassifier options;
# pre-registered in that section: which of them is measured on the real non-targets is chosen on
# held-out generated families, held-out synthetic speech, the CV accuracy and the targets' false rejection).
VARIANTS: dict[str, dict[str, Any]] = {
    "V0": {},
    "VS1": {"structure_check": 0.1},
    "VS2": {"structure_check": 0.1, "max_false_reject": 0.05},
    # round 2: the old total budget split over the three checks instead of added to
    "VS3": {"structure_check": 0.067, "max_false_reject": 0.067},
    "VS4": {"structure_check": 0.05, "max_false_reject": 0.05},
    "VF": {"structure_block": True},
    "VFS": {"structure_block": True, "structure_check": 0.1, "max_false_reject": 0.05},
    # session 21 ("Session 7"): one split-conformal limit on the max of the checks' standardised log
    # scores, the total budget (round 1's C0-C2 combined ranks instead, removed: a rank saturates at 1)
    "Z0": {"calibration": "conformal", "max_false_reject": 0.2},
    "Z1": {"calibration": "conformal", "max_false_reject": 0.2, "structure_score": True},
    "Z2": {"calibration": "conformal", "max_false_reject": 0.15, "structure_score": True},
}


def _fit(X: Sequence[np.ndarray], y: Sequence[str], groups: Sequence[str], sources: Sequence[str],
         extra: Sequence[tuple[str, np.ndarray]] = (), fps: float = 60.0, sr: int = 48000,
         options: Mapping[str, Any] | None = None) -> ActionClassifier:
    """A classifier on ``X``/``y`` (``sources``: their folder names) plus ``extra`` (family,
    clip) as generated ``other`` (own groups, one component per family); ``options``: more
    ``ActionClassifier`` arguments (a variant of ``VARIANTS``)."""
    return ActionClassifier(fps=fps, sr=sr, features=default_features(), **(options or {})).fit(
        [*X, *(a for _, a in extra)], [*y, *(["other"] * len(extra))],
        [*groups, *(f"generated:{i}" for i in range(len(extra)))],
        [*sources, *(f"generated:{f}" for f, _ in extra)])


def _ordered(clf: ActionClassifier, lp: np.ndarray, labels: Sequence[str]) -> np.ndarray:
    """``lp`` over ``clf.classes_`` reordered to ``labels`` (a class the fold lacks: -inf)."""
    return np.array([lp[clf.classes_.index(c)] if c in clf.classes_ else -np.inf for c in labels])


def _inner_oof(data: LabelledSet, train: np.ndarray, labels: list[str], n_folds: int, seed: int) -> np.ndarray:
    """Out-of-fold classifier log-posteriors (over ``labels``) for the clips of ``train``, from
    speaker-disjoint inner folds of it."""
    out = np.zeros((len(train), len(labels)))
    yt, gt = data.y[train], data.groups[train]
    k = min(n_folds, min(int(np.sum(yt == c)) for c in labels), len(set(gt.tolist())))
    for tr, te in _folds(yt, gt, k, seed):
        clf = _fit([data.X[train[i]] for i in tr], list(yt[tr]), list(gt[tr]), list(data.source[train[tr]]))
        for i in te:
            out[i] = _ordered(clf, clf.log_proba(data.X[train[i]]), labels)
    return out


# --- the cross-validation -------------------------------------------------------------------------
def cross_validate(folder: str | Path | LabelledSet, n_folds: int = 5, seed: int = 0, sr: int = 48000,
                   fps: float = 60.0, bank: ModelBank | None = None,
                   weights: Sequence[float] = (0.03, 0.1, 0.3, 1.0),
                   bank_ll: Sequence[Mapping[str, float]] | None = None,
                   generated: Sequence[tuple[str, np.ndarray]] = (),
                   options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Speaker-disjoint stratified k-fold accuracy: no speaker is in both train and test.

    ``generated``: (family, MFCCs) of generated ``other`` sounds, added to every training fold
    (as ``nsa detect train --generated-other`` adds them to its training set; never tested on).

    Also the calibration (ECE and reliability table of the top-class probability, raw softmax
    against the fitted temperature) and the open-set decision (``ActionClassifier.decide``).
    With a ``bank`` (or its per-action log-likelihoods ``bank_ll``, one dict per clip), also
    the bank alone, the classifier fused with it at each of ``weights`` (uncalibrated, as
    before), and ``fused_learned``: bank temperature and weight fitted per training fold
    (``fit_fusion`` on inner out-of-fold scores). ``options``: the classifier's (``_fit``).
    """
    data = folder if isinstance(folder, LabelledSet) else LabelledSet.load(folder, sr, fps)
    y, groups = data.y, data.groups
    labels = [c for c in CLASSES if c in set(y)]
    log_p = np.zeros((len(y), len(labels)))
    raw_p = np.zeros_like(log_p)
    open_pred = np.empty(len(y), dtype=object)
    temps, floors = [], []
    folds = _folds(y, groups, n_folds, seed)
    for train, test in folds:
        clf = _fit([data.X[i] for i in train], list(y[train]), list(groups[train]), list(data.source[train]),
                   generated, fps=fps, sr=sr, options=options)
        temps.append(clf.temperature_)
        floors.append(clf.reject_below_)
        for i in test:
            lp, dist, struct = clf.open_set_scores(data.X[i])
            log_p[i] = _ordered(clf, lp, labels)
            raw_p[i] = _ordered(clf, log_softmax(lp * clf.temperature_), labels)
            open_pred[i] = clf.decide(lp, dist, struct)[0]
    pred = np.array(labels, dtype=object)[np.argmax(log_p, axis=1)]
    yi = np.array([labels.index(c) for c in y])
    ece_raw, table_raw = expected_calibration_error(np.exp(raw_p), yi)
    ece_cal, table_cal = expected_calibration_error(np.exp(log_p), yi)
    out = {"n_clips": len(y), "n_speakers": len(set(groups)), "folds": n_folds, "seed": seed,
           "majority_baseline": float(max(np.mean(y == a) for a in labels)), "labels": labels,
           **_scores(y, pred, labels),
           "open_set": _scores(y, open_pred, labels),
           "calibration": {"ece_uncalibrated": ece_raw, "ece_calibrated": ece_cal,
                           "reliability_uncalibrated": table_raw, "reliability_calibrated": table_cal,
                           "temperature_per_fold": temps, "reject_below_per_fold": floors}}
    if bank is not None and bank_ll is None:
        bank_ll = [bank_action_loglik(bank, a) for a in data.X]
    if bank_ll is not None:
        ll = list(bank_ll)
        nf = [len(a) for a in data.X]
        acts = [a for a in labels if a in ll[0]]
        bank_pred = np.array([max(acts, key=d.__getitem__) for d in ll], dtype=object)
        out["bank_alone"] = _scores(y, bank_pred, labels)
        out["fused"] = {}
        for w in weights:
            fp = [labels[int(np.argmax(fuse(labels, log_p[i], ll[i], nf[i], w)))] for i in range(len(y))]
            out["fused"][f"{w:g}"] = _scores(y, np.array(fp, dtype=object), labels)
        fused = np.empty(len(y), dtype=object)
        learned = []
        for train, test in folds:
            inner = _inner_oof(data, train, labels, n_folds, seed)
            temp, w = fit_fusion(inner, [ll[i] for i in train], [nf[i] for i in train], y[train], labels)
            learned.append({"bank_temperature": temp, "weight": w})
            for i in test:
                fused[i] = labels[int(np.argmax(fuse(labels, log_p[i], ll[i], nf[i], w, temp)))]
        out["fused_learned"] = {**_scores(y, fused, labels), "per_fold": learned}
    return out


# --- open-set rejection -------------------------------------------------------------------------
def open_set_evaluate(data: LabelledSet, generated: Mapping[str, Sequence[np.ndarray]], n_folds: int = 5,
                      seed: int = 0, options: Mapping[str, Any] | None = None,
                      extra_heldout: Mapping[str, Sequence[np.ndarray]] | None = None,
                      score_real: bool = True, heldout: bool = True) -> dict[str, Any]:
    """Rejection of non-target sounds the classifier never trained on.

    Training per speaker-disjoint fold: the fold's target clips (labels in ACTIONS) plus the
    generated ``other`` families. Never trained on: every non-target clip of ``data`` (its
    cough/sigh folders), and per run one held-out generated family (each family in turn).
    Reported: rejection (``other`` after ``decide``) of the real non-targets per source label,
    of the held-out family, the false-rejection rate and open-set accuracy on the test targets,
    each also for the argmax alone (no confidence floor) and for a classifier without any
    generated ``other`` (4 actions and the floor only). ``options``: the classifier's (``_fit``);
    ``extra_heldout``: more never-trained sets (name -> MFCCs, e.g. synthetic speech), their
    rejection in every run (``extra_rejection``); ``score_real=False`` leaves the real
    non-targets unscored (a run that chooses a variant must not see them); ``heldout=False``
    skips the leave-one-family-out runs.
    """
    tgt = np.flatnonzero(np.isin(data.y, ACTIONS))
    non = np.flatnonzero(~np.isin(data.y, ACTIONS))
    folds = _folds(data.y[tgt], data.groups[tgt], n_folds, seed)
    families = list(generated)

    def run(train_families: Sequence[str], test_family: str | None) -> dict[str, Any]:
        extra = [(f, a) for f in train_families for a in generated[f]]
        rej_real: dict[str, list[float]] = {}
        rej_real_argmax: dict[str, list[float]] = {}
        rej_ho, rej_ho_argmax, frr, frr_argmax, acc = [], [], [], [], []
        rej_extra: dict[str, list[float]] = {}
        for tr, te in folds:
            tr, te = tgt[tr], tgt[te]
            clf = _fit([data.X[i] for i in tr], list(data.y[tr]), list(data.groups[tr]), list(data.source[tr]), extra,
                       options=options)

            def decisions(Xs: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
                scored = [clf.open_set_scores(a) for a in Xs]
                return (np.array([clf.decide(*sc)[0] for sc in scored]),
                        np.array([clf.classes_[int(np.argmax(sc[0]))] for sc in scored]))
            d_te, a_te = decisions([data.X[i] for i in te])
            acc.append(float(np.mean(d_te == data.y[te])))
            frr.append(float(np.mean(d_te == "other")))
            frr_argmax.append(float(np.mean(a_te == "other")))
            if score_real and len(non):
                d_non, a_non = decisions([data.X[i] for i in non])
                for s in sorted(set(data.source[non].tolist())):
                    m = data.source[non] == s
                    rej_real.setdefault(s, []).append(float(np.mean(d_non[m] == "other")))
                    rej_real_argmax.setdefault(s, []).append(float(np.mean(a_non[m] == "other")))
            for name, Xs in (extra_heldout or {}).items():
                rej_extra.setdefault(name, []).append(float(np.mean(decisions(Xs)[0] == "other")))
            if test_family is not None:
                d_ho, a_ho = decisions(generated[test_family])
                rej_ho.append(float(np.mean(d_ho == "other")))
                rej_ho_argmax.append(float(np.mean(a_ho == "other")))
        mean = lambda v: float(np.mean(v)) if len(v) else None  # noqa: E731
        r: dict[str, Any] = {"train_families": list(train_families), "target_accuracy": mean(acc),
             "false_rejection": mean(frr), "false_rejection_argmax": mean(frr_argmax),
             "real_rejection": {s: mean(v) for s, v in rej_real.items()},
             "real_rejection_argmax": {s: mean(v) for s, v in rej_real_argmax.items()},
             "real_rejection_all": mean([np.mean(v) for v in zip(*rej_real.values())]),
             "extra_rejection": {s: mean(v) for s, v in rej_extra.items()}}
        if test_family is not None:
            r.update({"heldout_family": test_family, "heldout_rejection": mean(rej_ho),
                      "heldout_rejection_argmax": mean(rej_ho_argmax)})
        return r

    return {"n_targets": len(tgt), "n_nontargets": len(non), "folds": n_folds, "seed": seed,
            "n_generated_per_family": {f: len(v) for f, v in generated.items()},
            "all_families": run(families, None),
            "no_generated": run([], None),
            "heldout": [run([g for g in families if g != f], f) for f in families] if heldout else []}


def rejection_attribution(data: LabelledSet, generated: Mapping[str, Sequence[np.ndarray]],
                          options: Mapping[str, Any] | None = None, n_folds: int = 5,
                          seed: int = 0) -> dict[str, dict[str, int]]:
    """Which check rejects which action's held-out real *targets* (the open-set folds, every
    generated family in training; no non-target is scored): per action the clips ``n``,
    ``rejected`` (``decide``), ``argmax_other``, and how many the ``floor``, the ``distance``
    check and the ``structure`` check each reject (``structure_only``: by nothing else)."""
    tgt = np.flatnonzero(np.isin(data.y, ACTIONS))
    extra = [(f, a) for f, v in generated.items() for a in v]
    rows = []
    for tr, te in _folds(data.y[tgt], data.groups[tgt], n_folds, seed):
        tr, te = tgt[tr], tgt[te]
        clf = _fit([data.X[i] for i in tr], list(data.y[tr]), list(data.groups[tr]), list(data.source[tr]), extra,
                   options=options)
        for i in te:
            lp, dist, struct = clf.open_set_scores(data.X[i])
            k = int(np.argmax(lp))
            lab = clf.classes_[k]
            act = lab in ACTIONS
            floor = act and float(np.exp(lp[k])) < clf.reject_below_
            far = act and clf.reject_distance_ > 0 and dist > clf.reject_distance_
            j = clf.s_actions_.index(lab) if lab in clf.s_actions_ else -1
            odd = j >= 0 and bool(struct[j] > clf.s_limit_[j])
            rows.append((data.y[i], lab, floor, far, odd, clf.decide(lp, dist, struct)[0]))
    out = {}
    for a in ACTIONS:
        r = [x for x in rows if x[0] == a]
        out[a] = {"n": len(r), "rejected": sum(x[5] == "other" for x in r),
                  "argmax_other": sum(x[1] == "other" for x in r), "floor": sum(x[2] for x in r),
                  "distance": sum(x[3] for x in r), "structure": sum(x[4] for x in r),
                  "structure_only": sum(x[4] and not (x[2] or x[3]) and x[1] != "other" for x in r)}
    return out


def variant_study(data: LabelledSet, generated: Mapping[str, Sequence[np.ndarray]],
                  speech: Sequence[np.ndarray], variants: Sequence[str], seeds: Sequence[int] = (0, 1, 2, 3, 4),
                  score_real: bool = False) -> dict[str, Any]:
    """Per variant of ``VARIANTS``: the 5-class CV accuracy per seed, the open set with every
    generated family (target false rejection, held-out ``speech`` rejection) and with each
    family held out, and whether it is eligible by session 6's pre-registered rule (CV mean >=
    0.85, target false rejection <= 24 %, >= 6 of 7 held-out families >= 80 %), its synthetic
    open-set score (mean rejection over the held-out families and speech) and the chosen one.
    ``score_real``: also the real non-targets (only for the one run of the chosen variant)."""
    out: dict[str, Any] = {"variants": {}}
    for name in variants:
        opts = VARIANTS[name]
        t0 = time.time()
        cv = [cross_validate(data, seed=s, options=opts)["accuracy"] for s in seeds]
        o = open_set_evaluate(data, generated, seed=seeds[0], options=opts, extra_heldout={"speech": speech},
                              score_real=score_real)
        ho = {h["heldout_family"]: h["heldout_rejection"] for h in o["heldout"]}
        allf = o["all_families"]
        score = float(np.mean([*ho.values(), allf["extra_rejection"]["speech"]]))
        eligible = bool(np.mean(cv) >= 0.85 and allf["false_rejection"] <= 0.24 and sum(v >= 0.8 for v in ho.values()) >= 6)
        out["variants"][name] = {"options": opts, "cv_accuracy_per_seed": cv, "cv_mean": float(np.mean(cv)),
                                 "false_rejection": allf["false_rejection"], "target_accuracy": allf["target_accuracy"],
                                 "speech_rejection": allf["extra_rejection"]["speech"], "heldout_rejection": ho,
                                 "heldout_families_met": int(sum(v >= 0.8 for v in ho.values())),
                                 "synthetic_score": score, "eligible": eligible,
                                 "real_rejection": allf["real_rejection"], "real_rejection_all": allf["real_rejection_all"],
                                 "seconds": time.time() - t0}
        print(name, json.dumps(out["variants"][name], default=float), flush=True)
    ok = {n: v for n, v in out["variants"].items() if v["eligible"]}
    ok = {n: v for n, v in ok.items() if n != "V0"}  # V0 is the reference, not a candidate
    if ok:  # the best synthetic score; within 2 points the earlier (simpler) variant of VARIANTS
        best = max(v["synthetic_score"] for v in ok.values())
        out["chosen"] = next(n for n in VARIANTS if n in ok and ok[n]["synthetic_score"] >= best - 0.02)
    else:
        out["chosen"] = None
    return out


# --- reports -------------------------------------------------------------------------------------
def cv_markdown(result: dict[str, Any], command: str) -> str:
    labels = result["labels"]
    lines = ["# Action classifier: speaker-disjoint cross-validation", "",
             f"Command: `{command}`", "",
             f"{result['n_clips']} clips, {result['n_speakers']} speakers, {result['folds']} folds "
             f"(StratifiedGroupKFold by speaker, seed {result['seed']}).", "",
             f"- accuracy: {result['accuracy']:.3f}",
             f"- balanced accuracy (mean per-class recall): {result['balanced_accuracy']:.3f}",
             f"- majority-class baseline: {result['majority_baseline']:.3f}"]
    if "open_set" in result:
        cal = result["calibration"]
        lines += [f"- with the open-set confidence floor (`decide`): accuracy {result['open_set']['accuracy']:.3f}",
                  f"- calibration (top-class probability, 10 bins): ECE {cal['ece_uncalibrated']:.3f} raw softmax, "
                  f"{cal['ece_calibrated']:.3f} at the temperature fitted on the training fold's inner folds "
                  f"(T per fold: {', '.join(f'{t:.2f}' for t in cal['temperature_per_fold'])})"]
    lines += ["", "| class | recall |", "| --- | --- |"]
    lines += [f"| {a} | {result['per_class'][a]:.3f} |" for a in labels]
    if "bank_alone" in result:
        lines += ["", "With the HMM bank (`nsa.live.choose.fuse`; weight 0 is the classifier alone):", "",
                  "| method | accuracy | balanced | " + " | ".join(labels) + " |",
                  "| --- | --- | --- |" + " --- |" * len(labels)]
        rows = [("classifier alone", result), ("bank alone", result["bank_alone"])]
        rows += [(f"fused, weight {w}", r) for w, r in result["fused"].items()]
        if "fused_learned" in result:
            rows.append(("fused, calibrated, weight learned per training fold", result["fused_learned"]))
        for name, r in rows:
            lines.append(f"| {name} | {r['accuracy']:.3f} | {r['balanced_accuracy']:.3f} | "
                         + " | ".join(f"{r['per_class'].get(a, float('nan')):.2f}" for a in labels) + " |")
        best_w, best = max(result["fused"].items(), key=lambda kv: kv[1]["accuracy"])
        verdict = "helps" if best["accuracy"] > result["accuracy"] else "does not help"
        lines += ["", f"Fusing the bank's likelihoods {verdict} on these clips (best fused accuracy "
                  f"{best['accuracy']:.3f} at weight {best_w}, classifier alone {result['accuracy']:.3f}); "
                  "`select.bank_weight` in config/live.toml follows this table."]
        if "fused_learned" in result:
            pf = result["fused_learned"]["per_fold"]
            lines += ["Learned per fold (bank temperature, weight): "
                      + ", ".join(f"({p['bank_temperature']:.3g}, {p['weight']:g})" for p in pf) + "."]
    lines += ["", "Confusion matrix (rows: true, columns: predicted):", "",
              "| true \\ pred | " + " | ".join(labels) + " |",
              "| --- |" + " --- |" * len(labels)]
    for a, row in zip(labels, result["confusion"]):
        lines.append(f"| {a} | " + " | ".join(str(v) for v in row) + " |")
    return "\n".join(lines) + "\n"


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.0f} %"


def open_set_markdown(report: dict[str, Any]) -> str:
    o = report["open_set"]
    allf, nog = o["all_families"], o["no_generated"]
    srcs = sorted(allf["real_rejection"])
    lines = ["# Open-set rejection and calibration of the action classifier (issue 9, item 4)", "",
             f"Data: `../shared/data/nonverbal` ({o['n_targets']} target clips of laugh/cry/sneeze/yawn, "
             f"{o['n_nontargets']} non-target clips: {', '.join(srcs)}); generated `other` "
             f"(`nsa.corpus.other_sounds`, through the corpus channel): "
             + ", ".join(f"{f} {n}" for f, n in o["n_generated_per_family"].items()) + " clips. "
             f"{o['folds']} speaker-disjoint folds over the target clips (seed {o['seed']}). "
             f"Machine: {report['machine']}, load average {report['load']}. "
             "The real non-target clips are never trained on here; per-clip rows are not kept.", "",
             "## Trained on the targets and generated `other` (every family)", "",
             "| | with the confidence floor | argmax only |", "| --- | --- | --- |"]
    for s in srcs:
        lines.append(f"| real {s} rejected | {_pct(allf['real_rejection'][s])} | {_pct(allf['real_rejection_argmax'][s])} |")
    lines += [f"| real targets falsely rejected | {_pct(allf['false_rejection'])} | {_pct(allf['false_rejection_argmax'])} |",
              f"| open-set accuracy on real targets | {_pct(allf['target_accuracy'])} | |", "",
              f"Without generated `other` (4 actions and the floor only): real non-targets rejected "
              f"{_pct(nog['real_rejection_all'])}, targets falsely rejected {_pct(nog['false_rejection'])}.", "",
              "## One generated family held out (trained on the others, tested on it)", "",
              "| held-out family | rejected (floor) | rejected (argmax) | real non-targets rejected | targets falsely rejected |",
              "| --- | --- | --- | --- | --- |"]
    for h in o["heldout"]:
        lines.append(f"| {h['heldout_family']} | {_pct(h['heldout_rejection'])} | {_pct(h['heldout_rejection_argmax'])} "
                     f"| {_pct(h['real_rejection_all'])} | {_pct(h['false_rejection'])} |")
    cv = report["cv"]
    cal = cv["calibration"]
    accs = report["cv_accuracy_per_seed"]
    ho = {h["heldout_family"]: h["heldout_rejection"] for h in o["heldout"]}
    lines += ["", "## Against the issue's targets", "",
              "| must show | measured | target | status |", "| --- | --- | --- | --- |",
              f"| classifier speaker-disjoint CV accuracy (5 classes, seeds {', '.join(map(str, report['cv_seeds']))}) "
              f"| mean {np.mean(accs):.3f} +- {np.std(accs):.3f} ({', '.join(f'{a:.3f}' for a in accs)}; yawn recall "
              f"{cv['per_class'].get('yawn', float('nan')):.2f} at seed {report['cv_seeds'][0]}) | >= 0.85 | "
              f"{'met' if min(accs) >= 0.85 else 'met on the mean' if np.mean(accs) >= 0.85 else 'not met'} "
              f"({sum(a >= 0.85 for a in accs)} of {len(accs)} seeds) |",
              f"| real coughs and sighs never trained on, rejected | {_pct(allf['real_rejection_all'])} "
              f"({', '.join(f'{s} {_pct(v)}' for s, v in allf['real_rejection'].items())}) | >= 80 % | "
              f"{'met' if (allf['real_rejection_all'] or 0) >= 0.8 else 'not met'} |",
              "| held-out generated family rejected | " + ", ".join(f"{f} {_pct(v)}" for f, v in ho.items())
              + f" | >= 80 % | {sum((v or 0) >= 0.8 for v in ho.values())} of {len(ho)} families |",
              f"| real targets falsely rejected (open set, all families) | {_pct(allf['false_rejection'])} | (reported) | |"]
    if "fused_learned" in cv:
        gain = cv["fused_learned"]["accuracy"] - cv["accuracy"]
        lines.append(f"| fused (calibrated, weight learned per training fold) vs classifier alone | "
                     f"{cv['fused_learned']['accuracy']:.3f} vs {cv['accuracy']:.3f} ({100 * gain:+.1f} points; "
                     f"bank alone {cv['bank_alone']['accuracy']:.3f}) | +3 points | {'met' if gain >= 0.03 else 'not met'} |")
    lines += ["", "## Calibration (5-class CV with the real cough/sigh as `other`)", "",
              f"ECE of the top-class probability: {cal['ece_uncalibrated']:.3f} raw softmax -> "
              f"{cal['ece_calibrated']:.3f} with the temperature fitted on each training fold's inner folds "
              f"(T: {', '.join(f'{t:.2f}' for t in cal['temperature_per_fold'])}).", "",
              "| bin | n | confidence raw | accuracy raw | | bin | n | confidence calibrated | accuracy calibrated |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    raw, calt = cal["reliability_uncalibrated"], cal["reliability_calibrated"]
    for i in range(max(len(raw), len(calt))):
        a = raw[i] if i < len(raw) else None
        b = calt[i] if i < len(calt) else None
        fa = f"| {a['lo']:.1f}-{a['hi']:.1f} | {a['n']} | {a['confidence']:.2f} | {a['accuracy']:.2f} |" if a else "| | | | |"
        fb = f" | {b['lo']:.1f}-{b['hi']:.1f} | {b['n']} | {b['confidence']:.2f} | {b['accuracy']:.2f} |" if b else " | | | | |"
        lines.append(fa + fb)
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m nsa.research.classifier_cv DIR --out docs/results/classifier_open_set``."""
    from nsa.io.atomic import write_text
    from nsa.parallel import bound_thread_pools

    bound_thread_pools()  # as the CLI runs

    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("dir")
    p.add_argument("--out", required=True, help="report path without suffix (.md and .json are written)")
    p.add_argument("--generated", type=int, default=20, help="generated clips per family")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="CV seeds (the first is the report's)")
    p.add_argument("--bank", help="a bank file, or 'default', for the fusion rows")
    p.add_argument("--cv-md", help="also write the seed-0 CV report here (docs/results/detect_nonverbal_cv.md)")
    p.add_argument("--study", nargs="+", choices=list(VARIANTS),
                   help="instead: the open-set variant study (``variant_study``), JSON to --out.json")
    p.add_argument("--speech", type=int, default=40, help="study: held-out voice-world speakers talking (200 on)")
    p.add_argument("--attribution", nargs="+", choices=list(VARIANTS),
                   help="instead: which check rejects which held-out real targets (``rejection_attribution``)")
    p.add_argument("--score-real", action="store_true",
                   help="study: also score the real non-targets (the one run of the chosen variant)")
    args = p.parse_args(argv)
    t0 = time.time()
    data = LabelledSet.load(args.dir)
    gen: dict[str, list[np.ndarray]] = {}
    for fam, A in generated_other(args.generated, seed=1):
        gen.setdefault(fam, []).append(A)
    if args.attribution:
        att = {v: rejection_attribution(data, gen, VARIANTS[v], seed=args.seeds[0]) for v in args.attribution}
        write_text(Path(args.out).with_suffix(".json"), json.dumps(att, indent=1))
        return 0
    if args.study:
        from nsa.hmm.bank_classifier import SPEECH, world_clips

        speech = world_clips((SPEECH,), 48000, 60.0, default_features(), args.speech, first=200)[0]
        study = variant_study(data, gen, speech, args.study, args.seeds, args.score_real)
        study.update({"machine": f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
                      "load": " ".join(f"{x:.1f}" for x in os.getloadavg()), "command": " ".join(sys.argv),
                      "generated_seed": 1, "speech_speakers": [200, 200 + args.speech - 1],
                      "score_real": args.score_real, "wall_s": time.time() - t0})
        write_text(Path(args.out).with_suffix(".json"), json.dumps(study, indent=1, default=float))
        return 0
    bank_ll = None
    if args.bank:
        from nsa.hmm.bank import Bank
        from nsa.hmm.train import default_bank

        bank = default_bank() if args.bank == "default" else Bank.load(args.bank)
        bank_ll = [bank_action_loglik(bank, a) for a in data.X]
    cvs = [cross_validate(data, seed=s, bank_ll=bank_ll) for s in args.seeds]
    report = {"machine": f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}",
              "load": " ".join(f"{x:.1f}" for x in os.getloadavg()), "command": " ".join(sys.argv),
              "generated_seed": 1, "cv_seeds": list(args.seeds),
              "cv_accuracy_per_seed": [c["accuracy"] for c in cvs], "cv": cvs[0],
              "open_set": open_set_evaluate(data, gen, seed=args.seeds[0])}
    report["wall_s"] = time.time() - t0
    out = Path(args.out)
    write_text(out.with_suffix(".json"), json.dumps(report, indent=1, default=float))
    write_text(out.with_suffix(".md"), open_set_markdown(report))
    if args.cv_md:
        write_text(args.cv_md, cv_markdown(cvs[0], str(report["command"])))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
