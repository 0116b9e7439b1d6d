"""Proxy shifts between synthetic sources: which recipe of the default action classifier
transfers (issue 9). No real data is read: this is where a recipe is chosen before anything is
measured on ``../shared/data`` (docs/results/cross_synth.md, its pre-registered rule).

Shifts (train -> test, speaker-disjoint; accuracy over laugh/cry/sneeze/yawn, argmax):

* ``S1a world->corpus``: the voice world (seed 0, speakers 1-120) -> the corpus generator's
  performers (``nsa.corpus.voice``: the default bank's takes of P01-P08, and P09-P16 it never saw);
* ``S1b corpus->world``: the default bank's takes -> held-out world speakers 201-260;
* ``S2 crop/tempo``: the shipped training set (world + the bank's takes) -> held-out world
  speakers, each event cropped to 40-100 % and resampled at tempo x0.7-1.4, re-cut to its event;
* ``S3f`` / ``S3s`` spectral rate: the same held-out speakers, the cepstra's fast part (around a
  7-frame moving average; energy untouched) scaled x1.2-1.6 / x0.6-0.85 per event;
* ``S4 seed``: the shipped training set -> held-out speakers 201-260 of world seed 1;
* ``ID`` (a constraint, not a shift): held-out speakers 201-260 of seed 0 as they are.

A recipe is how the classifier is trained on a source: training-time augmentation
(``nsa.hmm.bank_classifier.augmented``), the LDA's shrinkage, or a feature-group ablation
(``GROUPS``; diagnostic: the shipped ``ActionClassifier`` has no feature mask). Each is fitted as
``ActionClassifier`` fits (standardised clip features, lsqr shrinkage LDA) and scored by its
argmax, which equals the classifier's decision with no open-set floor.

    .venv/bin/python tools/cross_synth.py [--copies 2] [--jobs 2]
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

HELD_FIRST, HELD_N = 200, 60           # held-out world speakers 201-260 (as tools/world_dev.py)
UNSEEN = tuple(range(8, 16))            # corpus performers P09-P16, in no bank
UNSEEN_TAKES = (0, 1)
SHIFT_SEED = 1                          # the shifts' own draws (augmentation uses its seed 0)
FAST, SLOW = (1.2, 1.6), (0.6, 0.85)
SHIFTS = ("S1a world->corpus", "S1b corpus->world", "S2 crop/tempo", "S3f spectral faster",
          "S3s spectral slower", "S4 world seed 1")


def feature_groups(d: int) -> dict[str, np.ndarray]:
    """Column indices of ``nsa.classify_features.clip_features`` (``d`` front-end columns) by
    what they encode: ``abs_duration`` (active duration, span, log frame count), ``voice`` (the
    cepstra's means, the cepstra at the peak, the quantiles of c1-c4: voice and channel),
    ``dynamics`` (mean |delta c|, the deltas' spread, the spectral flux: c1 on)."""
    env = 3 * d
    quant = env + 10 + 5 + d + (d - 1)
    dstd = quant + 15
    return {"abs_duration": np.array([env + 0, env + 3, env + 9]),
            "voice": np.r_[1:d, env + 15 + d:env + 15 + d + d - 1,
                           [quant + 5 * q + c for q in range(3) for c in range(1, 5)]],
            "dynamics": np.r_[2 * d + 1:3 * d, dstd + 1:dstd + d, dstd + d:dstd + d + 4]}


RECIPES: dict[str, dict[str, Any]] = {
    "baseline (shipped)": {},
    "aug time": {"augment": ("time",)},
    "aug spectral": {"augment": ("spectral",)},
    "aug channel": {"augment": ("channel",)},
    "aug time+spectral": {"augment": ("time", "spectral")},
    "aug time+spectral+channel": {"augment": ("time", "spectral", "channel")},
    "shrinkage 0.3": {"shrinkage": 0.3},
    "shrinkage 0.7": {"shrinkage": 0.7},
    "aug time+spectral+channel, shrinkage 0.3": {"augment": ("time", "spectral", "channel"), "shrinkage": 0.3},
    # "originals": the shrinkage the un-augmented clips ask for (bank_classifier.original_shrinkage),
    # as train_bank_classifier(augment=...) fits; added after the first run showed "auto" shrinking
    # three times less on augmented copies (0.22 -> 0.07) and the corpus shift losing 10 points
    **{f"aug {'+'.join(k)}, shrinkage of the originals": {"augment": k, "shrinkage": "originals"}
       for k in (("time",), ("spectral",), ("channel",), ("time", "spectral"), ("time", "spectral", "channel"))},
    "drop abs_duration (diagnostic)": {"drop": ("abs_duration",)},
    "drop voice (diagnostic)": {"drop": ("voice",)},
    "drop dynamics (diagnostic)": {"drop": ("dynamics",)},
    "drop voice+abs_duration (diagnostic)": {"drop": ("voice", "abs_duration")},
}


def scale_fast(A: np.ndarray, k: float, w: int = 7) -> np.ndarray:
    """``A`` with its cepstra's fast part (the residual around a ``w``-frame moving average,
    columns 1 on) scaled by ``k``: how fast the spectrum changes, the envelope untouched."""
    B = np.array(A, dtype=float)
    P = np.pad(B[:, 1:], ((w // 2, w // 2), (0, 0)), mode="edge")
    slow = np.stack([np.convolve(P[:, j], np.ones(w) / w, mode="valid") for j in range(P.shape[1])], axis=1)
    B[:, 1:] = slow + k * (B[:, 1:] - slow)
    return B


def shifted(X: list[np.ndarray], shift: str, seed: int = SHIFT_SEED) -> list[np.ndarray]:
    """``X`` through one of the test-time shifts (``crop``, ``fast``, ``slow``), seeded."""
    from nsa.hmm.bank_classifier import crop_tempo

    rng = np.random.default_rng(seed)
    if shift == "crop":
        return [crop_tempo(A, rng) for A in X]
    lo, hi = FAST if shift == "fast" else SLOW
    return [scale_fast(A, rng.uniform(lo, hi)) for A in X]


class RecipeModel:
    """A recipe fitted on (frames, labels, groups): standardised clip features (minus the
    dropped groups) -> shrinkage LDA, as ``ActionClassifier._fit_linear``."""

    def __init__(self, fps: float, augment: tuple[str, ...] = (), shrinkage: float | str = "auto",
                 drop: tuple[str, ...] = (), copies: int = 2, seed: int = 0):
        self.fps, self.augment, self.shrinkage, self.drop = fps, tuple(augment), shrinkage, tuple(drop)
        self.copies, self.seed = copies, seed

    def features(self, X: list[np.ndarray]) -> np.ndarray:
        from nsa.classify_features import clip_features

        F = np.stack([clip_features(A, self.fps) for A in X])
        if self.drop:
            groups = feature_groups(X[0].shape[1])
            keep = np.setdiff1d(np.arange(F.shape[1]), np.concatenate([groups[g] for g in self.drop]))
            F = F[:, keep]
        return F

    def fit(self, X: list[np.ndarray], y: list[str], groups: list[str]) -> RecipeModel:
        from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

        from nsa.hmm.bank_classifier import augmented, original_shrinkage

        shrinkage = original_shrinkage(X, y, self.fps) if self.shrinkage == "originals" else self.shrinkage
        Xa, ya, _ = augmented(X, y, groups, self.augment, self.copies, self.seed)
        F = self.features(Xa)
        self.mean_, self.scale_ = F.mean(0), F.std(0)
        self.scale_[self.scale_ < 1e-9] = 1.0
        self.lda_ = LinearDiscriminantAnalysis(solver="lsqr", shrinkage=shrinkage).fit(
            (F - self.mean_) / self.scale_, ya)
        return self

    def score(self, X: list[np.ndarray], y: list[str]) -> tuple[float, dict[str, dict[str, int]]]:
        """(accuracy, confusion: per true action the count of each predicted one) on ``X``."""
        pred = self.lda_.predict((self.features(X) - self.mean_) / self.scale_)
        yt = np.asarray(y)
        acts = [a for a in self.lda_.classes_ if a in set(y)]
        conf = {t: {str(q): int(np.sum((yt == t) & (pred == q))) for q in self.lda_.classes_} for t in acts}
        return float(np.mean(pred == yt)), conf


def _corpus_take(perf: int, action: str, take: int, sr: int, fps: float, features: Any) -> np.ndarray:
    from nsa.corpus.make import TakeSpec, generate_take
    from nsa.hmm.bank_classifier import event_span
    from nsa.hmm.takes import audio_features

    spec = TakeSpec(perf_index=perf, action=action, take=take, seed=0, fps=int(fps), sr=sr, noise_mm=0.0,
                    dropouts=0.0)
    audio, _, _ = generate_take(spec)
    return event_span(audio_features(audio, sr, fps, features)).astype(np.float32)


def unseen_corpus(bank: Any, actions: tuple[str, ...], jobs: int) -> tuple[list[np.ndarray], list[str], list[str]]:
    """(event frames, action, performer) of the corpus generator's performers ``UNSEEN``, takes
    ``UNSEEN_TAKES`` (seed 0, the default corpus's channel model), cached."""
    from nsa.hmm.bank_classifier import _cached_clips
    from nsa.parallel import run_tasks

    keys = [(p, a, t) for p in UNSEEN for a in actions for t in UNSEEN_TAKES]

    def build() -> tuple[list[np.ndarray], list[str], list[str]]:
        calls = [(_corpus_take, (p, a, t, int(bank.sr), float(bank.fps), bank.features)) for p, a, t in keys]
        X = run_tasks(calls, jobs, f"corpus performers P{UNSEEN[0] + 1:02d}-P{UNSEEN[-1] + 1:02d}")
        return [np.asarray(A, dtype=float) for A in X], [k[1] for k in keys], [f"P{k[0] + 1:02d}" for k in keys]

    tag = f"corpus unseen {UNSEEN} takes {UNSEEN_TAKES} s0 {bank.sr} {bank.fps} {','.join(actions)} "
    return _cached_clips("cross-synth-corpus", tag, bank.features, build)


def run(copies: int = 2, jobs: int = 2, recipes: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    from nsa.hmm.bank_classifier import bank_actions, bank_takes, cached_world_clips
    from nsa.hmm.train import default_bank

    bank = default_bank()
    acts = bank_actions(bank)
    world = cached_world_clips(acts, bank.sr, bank.fps, bank.features, n_jobs=jobs)
    held0 = cached_world_clips(acts, bank.sr, bank.fps, bank.features, HELD_N, jobs, 0, HELD_FIRST)
    held1 = cached_world_clips(acts, bank.sr, bank.fps, bank.features, HELD_N, jobs, 1, HELD_FIRST)
    takes = bank_takes(bank)
    unseen = unseen_corpus(bank, acts, jobs)
    shipped = (world[0] + takes[0], world[1] + takes[1], world[2] + takes[2])
    corpus_X, corpus_y = takes[0] + unseen[0], takes[1] + unseen[1]
    tests = {"S2 crop/tempo": shifted(held0[0], "crop"), "S3f spectral faster": shifted(held0[0], "fast"),
             "S3s spectral slower": shifted(held0[0], "slow")}
    out: dict[str, Any] = {}
    for name, r in (recipes or RECIPES).items():
        t0 = time.perf_counter()

        def model(train: tuple[list[np.ndarray], list[str], list[str]]) -> RecipeModel:
            return RecipeModel(bank.fps, copies=copies, **r).fit(*train)

        m_world, m_bank, m_ship = model(world), model(takes), model(shipped)
        scored = {"S1a world->corpus": m_world.score(corpus_X, corpus_y),
                  "S1b corpus->world": m_bank.score(held0[0], held0[1]),
                  **{s: m_ship.score(X, held0[1]) for s, X in tests.items()},
                  "S4 world seed 1": m_ship.score(held1[0], held1[1]),
                  "ID held-out world": m_ship.score(held0[0], held0[1])}
        acc = {s: a for s, (a, _) in scored.items() if s in SHIFTS}
        row = {"shifts": acc, "mean": float(np.mean(list(acc.values()))), "worst": float(min(acc.values())),
               "ID held-out world": scored["ID held-out world"][0],
               "confusion": {s: c for s, (_, c) in scored.items()},
               "S1a unseen P09-P16 only": m_world.score(unseen[0], unseen[1])[0],
               "recipe": {k: list(v) if isinstance(v, tuple) else v for k, v in r.items()},
               "eligible": "drop" not in r, "seconds": time.perf_counter() - t0}
        out[name] = row
        print(f"{name:45s} worst {row['worst']:.3f} mean {row['mean']:.3f} ID {row['ID held-out world']:.3f} "
              + " ".join(f"{v:.3f}" for v in acc.values()), flush=True)
    sizes = {"world train": len(world[1]), "bank takes": len(takes[1]), "unseen corpus": len(unseen[1]),
             "held-out seed 0": len(held0[1]), "held-out seed 1": len(held1[1])}
    return {"recipes": out, "clips": sizes, "copies": copies}


def select(recipes: dict[str, Any], baseline: str = "baseline (shipped)") -> dict[str, Any]:
    """The pre-registered rule (docs/results/cross_synth.md): among eligible recipes with ID >=
    0.85 and S4 >= the baseline's - 0.02, the best worst-shift accuracy (ties within 0.01 to the
    better mean); a shipping candidate only when its worst beats the baseline's by >= 0.02."""
    base = recipes[baseline]
    ok = {n: r for n, r in recipes.items() if r["eligible"] and r["ID held-out world"] >= 0.85
          and r["shifts"]["S4 world seed 1"] >= base["shifts"]["S4 world seed 1"] - 0.02}
    best_worst = max(r["worst"] for r in ok.values())
    tied = {n: r for n, r in ok.items() if r["worst"] >= best_worst - 0.01}
    chosen = max(tied, key=lambda n: tied[n]["mean"])
    return {"chosen": chosen, "candidate": bool(recipes[chosen]["worst"] >= base["worst"] + 0.02),
            "eligible_passing_constraints": sorted(ok)}


def markdown(res: dict[str, Any]) -> str:
    rows = res["recipes"]
    head = "| recipe | worst | mean | " + " | ".join(SHIFTS) + " | ID held-out world | unseen P09-P16 |"
    lines = [head, "|" + " --- |" * (len(SHIFTS) + 5)]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['worst']:.3f} | {r['mean']:.3f} | "
                     + " | ".join(f"{r['shifts'][s]:.3f}" for s in SHIFTS)
                     + f" | {r['ID held-out world']:.3f} | {r['S1a unseen P09-P16 only']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--copies", type=int, default=2)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "cross_synth.json"))
    args = ap.parse_args(argv)
    from nsa.io.atomic import write_text
    from nsa.parallel import bound_thread_pools

    bound_thread_pools()
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    res = run(args.copies, args.jobs)
    res["selection"] = select(res["recipes"])
    res.update({"machine": f"{platform.machine()} {os.cpu_count()} cores, shared",
                "seconds": time.perf_counter() - t0, "load_average": {"start": load0, "end": os.getloadavg()}})
    print(markdown(res))
    print(json.dumps(res["selection"], indent=1))
    write_text(Path(args.out), json.dumps(res, indent=1) + "\n")
    print("wrote", args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
