"""Expressive motion on the corpus (issue 10 items 3-6): head motion, GV ratios, per-region error.

T1 (person x action models, K=10, the first half of each cell's takes trained) and T3 (one
performer left out, the best-likelihood model of the take's action; ``--t3-folds`` performers):

- avhmm+ as shipped before issue 10 (``detail``, ``gv``, ``head`` off), as shipped with corpus
  v4 (transition weight 1, GV to the full training GV), without GV, and now (``[synth.plus]``),
  and the ridge and kNN baselines: RMS (mm) and velocity error (mm/s), per action and per region;
- per marker group, synthesised / true variance (GV ratio), mean over the held-out takes;
- head: RMS (deg) and correlation of synthesised pitch/yaw/roll against the take's own head
  motion (``nsa.prep.headpose``), and the RMS of holding the head still (neutral);
- per-region reconstruction error of the 95 % PCA (pooled) and per-region PCA on T1's test takes.

    nice -n 10 .venv/bin/python bench/bench_expressive.py [--performers 8 --takes 8] [--t3-folds 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import report  # noqa: E402


def head_metrics(H: np.ndarray | None, truth: np.ndarray) -> dict[str, float]:
    out = {}
    for k, name in enumerate(("pitch", "yaw", "roll")):
        t = truth[:, k]
        out[f"head_{name}_neutral_rms_deg"] = float(np.degrees(np.sqrt(np.mean(t ** 2))))
        if H is None:
            continue
        h = H[:, k]
        out[f"head_{name}_rms_deg"] = float(np.degrees(np.sqrt(np.mean((h - t) ** 2))))
        out[f"head_{name}_corr"] = float(np.corrcoef(h, t)[0, 1]) if h.std() > 0 and t.std() > 0 else 0.0
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--performers", type=int, default=8)
    ap.add_argument("--takes", type=int, default=8)
    ap.add_argument("--t3-folds", type=int, default=2)
    ap.add_argument("--t3-performers", default=None,
                    help="comma-separated performers to hold out in T3 (default: the first --t3-folds)")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    from threadpoolctl import threadpool_limits

    from nsa.corpus import default_corpus
    from nsa.dataset import Dataset
    from nsa.hmm import gv
    from nsa.config import load_model_config
    from nsa.hmm.synth import Synthesizer, combine_frames, plus_options
    from nsa.hmm.takes import features_config, prepare_takes
    from nsa.hmm.train import fit_models, fit_preprocessor, hmm_params
    from nsa.markers import EXPRESSIVE_GROUPS, indices
    from nsa.prep.pca import PCA
    from nsa.prep.regional import region_errors, regional_pca
    from nsa.research.baselines import KnnRegressor, RidgeRegressor
    from nsa.research.evaluate import half_split, held_out_fold, rms_mm, velocity_error

    t_start = time.perf_counter()
    corpus = default_corpus(performers=args.performers, takes=args.takes)
    raw = Dataset.load(corpus).load_takes()
    cfg = features_config()
    plus = plus_options()
    variants = {"avhmm+ before": dataclasses.replace(plus, weight=1.0, detail=False, gv=False, head=False),
                "avhmm+ v4": dataclasses.replace(plus, weight=1.0, gv_scale=1.0),
                "avhmm+ no GV": dataclasses.replace(plus, gv=False),
                "avhmm+": plus}
    top_n = load_model_config()["bank"]["plus_top_n"]
    params = hmm_params({"random_state": 0, "n_states": 10})
    rows: list[dict] = []
    cache: dict = {}

    def synth(model, prep, opts):
        if (id(model), opts) not in cache:
            cache[(id(model), opts)] = Synthesizer(model, prep, opts)
        return cache[(id(model), opts)]

    def region_rms(X, Y):
        return {f"rms_{g}_mm": float(np.sqrt(((X[:, indices(n)] - Y[:, indices(n)]) ** 2).sum(-1).mean()))
                for g, n in EXPRESSIVE_GROUPS.items()}

    def evaluate_take(table, take, models, prep, base):
        truth_var = gv.group_variance(take.X)
        outs = {}
        for name, opts in variants.items():
            # as nsa eval: one model in T1; T3 combines the top-n (GV once on their average)
            f = combine_frames([synth(m, prep, opts) for m in models], take.A)
            outs[name] = (f.markers, f.head if opts.head else None)
        for name, b in base.items():
            outs[name] = (prep.inverse(b.predict(take.A)), None)
        for name, (X, H) in outs.items():
            gvs = gv.group_variance(X)
            rows.append({"table": table, "take": take.take_id, "action": take.action, "method": name,
                         "rms_mm": rms_mm(X, take.X), "vel_err_mm_s": velocity_error(X, take.X, 60.0),
                         **region_rms(X, take.X),
                         **{f"gv_{g}": gvs[g] / truth_var[g] for g in EXPRESSIVE_GROUPS},
                         **head_metrics(H, take.head)})

    with threadpool_limits(1):
        # T1
        numbers = {t.take_id: t.record.take for t in raw}
        train_ids = {t.take_id for t in half_split(raw, numbers)[0]}
        prep = fit_preprocessor([r for r in raw if r.take_id in train_ids])
        prepared = prepare_takes(raw, prep, cfg)
        train = [t for t in prepared if t.take_id in train_ids]
        test = [t for t in prepared if t.take_id not in train_ids]
        entries = fit_models(train, "person-action", params, args.jobs)
        models = {(e.person, e.action): e.model for e in entries}
        groups: dict = {}
        for t in train:
            groups.setdefault((t.performer, t.action), []).append(t)
        for take in test:
            g = groups[(take.performer, take.action)]
            V, A = [t.V for t in g], [t.A for t in g]
            base = {"ridge": RidgeRegressor().fit(V, A), "knn": KnnRegressor().fit(V, A)}
            evaluate_take("T1", take, [models[(take.performer, take.action)]], prep, base)
        # per-region reconstruction error on T1's held-out frames
        Xtr = np.concatenate([t.X for t in train]).reshape(-1, 90)
        Xte = np.concatenate([t.X for t in test]).reshape(-1, 90)
        pcas = {"pooled 95%": PCA(0.95).fit(Xtr), "per-region 95%": regional_pca(Xtr, 0.95)}
        recon = {name: {"components": int(p.n_components_), **region_errors(Xte, p)} for name, p in pcas.items()}
        # T3
        performers = sorted({t.performer for t in raw})
        from nsa.hmm.bank import Bank
        held_out = args.t3_performers.split(",") if args.t3_performers else performers[:args.t3_folds]
        for p in held_out:
            prep3, train3, test3 = held_out_fold(raw, p, cfg)
            ents = fit_models(train3, "person-action", params, args.jobs)
            bank = Bank(ents, prep3, cfg, fps=60.0)
            by_action: dict = {}
            for t in train3:
                by_action.setdefault(t.action, []).append(t)
            for take in test3:
                names = [e.name for e in ents if e.action == take.action]
                scores = bank.score(take.A, names)
                ranked = sorted(names, key=lambda n: scores[n], reverse=True)
                g = by_action[take.action]
                V, A = [t.V for t in g], [t.A for t in g]
                base = {"ridge": RidgeRegressor().fit(V, A), "knn": KnnRegressor().fit(V, A)}
                evaluate_take("T3", take, [bank.model(n) for n in ranked[:top_n]], prep3, base)

    summary = []
    for table in ("T1", "T3"):
        for method in [*variants, "ridge", "knn"]:
            rs = [r for r in rows if r["table"] == table and r["method"] == method]
            if not rs:
                continue
            keys = [k for k in rs[0] if k not in ("table", "take", "action", "method")]
            per_action = {f"rms_{a}_mm": float(np.mean([r["rms_mm"] for r in rs if r["action"] == a]))
                          for a in sorted({r["action"] for r in rs})}
            summary.append({"table": table, "method": method, "takes": len(rs),
                            **{k: float(np.nanmean([r.get(k, np.nan) for r in rs])) for k in keys},
                            **per_action})
    report("expressive", summary, {"reconstruction": recon, "takes": rows,
                                   "corpus": str(corpus), "t3_folds": held_out,
                                   "seconds": time.perf_counter() - t_start})
    print({n: {g: round(v[g]["rms_mm"], 3) for g in EXPRESSIVE_GROUPS} | {"components": v["components"]}
           for n, v in recon.items()})


if __name__ == "__main__":
    main()
