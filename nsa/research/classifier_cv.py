"""The action classifier's speaker-disjoint cross-validation, alone and fused with a bank, and
its Markdown report (``nsa detect train --cv N --md FILE``; docs/results/detect_nonverbal_cv.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nsa.classify import CLASSES, ActionClassifier, clip_mfcc, default_features, scan_folder
from nsa.live.choose import bank_action_loglik, fuse
from nsa.live.ports import ModelBank


def _scores(y: np.ndarray, pred: np.ndarray, labels: list[str]) -> dict[str, Any]:
    conf = np.array([[int(np.sum((y == a) & (pred == b))) for b in labels] for a in labels])
    per_class = {a: float(conf[i, i] / conf[i].sum()) for i, a in enumerate(labels)}
    return {"accuracy": float(np.mean(pred == y)),
            "balanced_accuracy": float(np.mean(list(per_class.values()))),
            "per_class": per_class, "confusion": conf.tolist()}


def cross_validate(folder: str | Path, n_folds: int = 5, seed: int = 0, sr: int = 48000,
                   fps: float = 60.0, bank: ModelBank | None = None,
                   weights: Sequence[float] = (0.03, 0.1, 0.3, 1.0)) -> dict[str, Any]:
    """Speaker-disjoint stratified k-fold accuracy: no speaker is in both train and test.

    With a ``bank``, also the bank alone (its per-action likelihoods; "other" cannot win) and
    the classifier fused with it at each of ``weights`` (``fuse``), on the same folds.
    """
    from sklearn.model_selection import StratifiedGroupKFold

    clips = scan_folder(folder)
    feats = default_features()
    X = [clip_mfcc(c.path, sr, fps, feats) for c in clips]
    y = np.array([c.label for c in clips])
    groups = np.array([c.speaker for c in clips])
    labels = [c for c in CLASSES if c in set(y)]
    log_p = np.zeros((len(y), len(labels)))
    cv = StratifiedGroupKFold(n_splits=n_folds, shuffle=True, random_state=seed)
    for train, test in cv.split(np.zeros(len(y)), y, groups):
        assert not set(groups[train]) & set(groups[test])
        clf = ActionClassifier(fps=fps, sr=sr, features=feats).fit([X[i] for i in train], list(y[train]))
        order = [clf.classes_.index(c) for c in labels]
        for i in test:
            log_p[i] = clf.log_proba(X[i])[order]
    pred = np.array(labels, dtype=object)[np.argmax(log_p, axis=1)]
    out = {"n_clips": len(y), "n_speakers": len(set(groups)), "folds": n_folds, "seed": seed,
           "majority_baseline": float(max(np.mean(y == a) for a in labels)), "labels": labels,
           **_scores(y, pred, labels)}
    if bank is not None:
        ll = [bank_action_loglik(bank, a) for a in X]
        acts = [a for a in labels if a in ll[0]]
        bank_pred = np.array([max(acts, key=d.get) for d in ll], dtype=object)
        out["bank_alone"] = _scores(y, bank_pred, labels)
        out["fused"] = {}
        for w in weights:
            fp = [labels[int(np.argmax(fuse(labels, log_p[i], ll[i], len(X[i]), w)))] for i in range(len(y))]
            out["fused"][f"{w:g}"] = _scores(y, np.array(fp, dtype=object), labels)
    return out


def cv_markdown(result: dict[str, Any], command: str) -> str:
    labels = result["labels"]
    lines = ["# Action classifier: speaker-disjoint cross-validation", "",
             f"Command: `{command}`", "",
             f"{result['n_clips']} clips, {result['n_speakers']} speakers, {result['folds']} folds "
             f"(StratifiedGroupKFold by speaker, seed {result['seed']}).", "",
             f"- accuracy: {result['accuracy']:.3f}",
             f"- balanced accuracy (mean per-class recall): {result['balanced_accuracy']:.3f}",
             f"- majority-class baseline: {result['majority_baseline']:.3f}", "",
             "| class | recall |", "| --- | --- |"]
    lines += [f"| {a} | {result['per_class'][a]:.3f} |" for a in labels]
    if "bank_alone" in result:
        lines += ["", "With the HMM bank (`nsa.live.choose.fuse`; weight 0 is the classifier alone):", "",
                  "| method | accuracy | balanced | " + " | ".join(labels) + " |",
                  "| --- | --- | --- |" + " --- |" * len(labels)]
        rows = [("classifier alone", result), ("bank alone", result["bank_alone"])]
        rows += [(f"fused, weight {w}", r) for w, r in result["fused"].items()]
        for name, r in rows:
            lines.append(f"| {name} | {r['accuracy']:.3f} | {r['balanced_accuracy']:.3f} | "
                         + " | ".join(f"{r['per_class'][a]:.2f}" for a in labels) + " |")
        best_w, best = max(result["fused"].items(), key=lambda kv: kv[1]["accuracy"])
        verdict = "helps" if best["accuracy"] > result["accuracy"] else "does not help"
        lines += ["", f"Fusing the bank's likelihoods {verdict} on these clips (best fused accuracy "
                  f"{best['accuracy']:.3f} at weight {best_w}, classifier alone {result['accuracy']:.3f}); "
                  "`select.bank_weight` in config/live.toml follows this table."]
    lines += ["", "Confusion matrix (rows: true, columns: predicted):", "",
              "| true \\ pred | " + " | ".join(labels) + " |",
              "| --- |" + " --- |" * len(labels)]
    for a, row in zip(labels, result["confusion"]):
        lines.append(f"| {a} | " + " | ".join(str(v) for v in row) + " |")
    return "\n".join(lines) + "\n"
