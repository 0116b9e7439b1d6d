"""Synthesis-core benchmark: training time of the paper's experiments (T1, T2, one T3 fold),
offline synthesis real-time factor for a K = 20 per-action model, the low-level step's cost as
partitions grow (and what a beam costs in accuracy), the fixed-lag per-frame cost, and the size
of a model file.

    python bench/bench_synth.py            # the default corpus (8 performers x 4 actions x 8 takes)
    python bench/bench_synth.py --quick    # 3 performers x 3 takes, small K

Timings are wall-clock on a shared 2-core machine; compare rows within one run.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report  # noqa: E402


def _time(fn, repeat: int = 1) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a small corpus and small K")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out-dir", default="out/bench")
    args = ap.parse_args(argv)

    from threadpoolctl import threadpool_limits

    from nsa.corpus import default_corpus, make_corpus
    from nsa.dataset import Dataset
    from nsa.research.evaluate import half_split, rms_mm
    from nsa.hmm import viterbi
    from nsa.hmm.train import fit_models, fit_preprocessor, hmm_params
    from nsa.hmm.modelfile import save_model
    from nsa.hmm.takes import features_config, prepare_takes
    from nsa.hmm.synth import PAPER, FixedLagSynthesizer, SynthOptions, Synthesizer, plus_options

    rng = np.random.default_rng(0)
    tmp = Path(tempfile.mkdtemp(prefix="nsa-bench-synth-"))
    corpus = make_corpus(tmp / "corpus", performers=3, takes=3, seed=0) if args.quick \
        else default_corpus()
    k1, k2 = (4, 6) if args.quick else (10, 20)
    ds = Dataset.load(corpus)
    raw = ds.load_takes()
    numbers = {t.take_id: t.record.take for t in raw}
    train_ids = {t.take_id for t in half_split(raw, numbers)[0]}
    prep = fit_preprocessor([t for t in raw if t.take_id in train_ids])
    cfg = features_config()
    takes = prepare_takes(raw, prep, cfg)
    train = [t for t in takes if t.take_id in train_ids]
    test = [t for t in takes if t.take_id not in train_ids]
    params = hmm_params()
    rows: list[dict] = []

    # Training time of each experiment's models (the protocol's restarts and iterations).
    t0 = time.perf_counter()
    fit_models(train, "person-action", {**params, "n_states": k1}, args.jobs)
    rows.append({"what": f"train T1 ({len({(t.performer, t.action) for t in train})} models, K={k1})",
                 "value": time.perf_counter() - t0, "unit": "s"})
    t0 = time.perf_counter()
    t2 = fit_models(train, "action", {**params, "n_states": k2}, args.jobs)
    rows.append({"what": f"train T2 ({len(t2)} models, K={k2})", "value": time.perf_counter() - t0,
                 "unit": "s"})
    held = ds.performers[0]
    others = [t for t in raw if t.performer != held]
    t0 = time.perf_counter()
    fold_prep = fit_preprocessor(others)
    fit_models(prepare_takes(others, fold_prep, cfg), "person-action", {**params, "n_states": k1},
               args.jobs)
    rows.append({"what": f"train one T3 fold ({held} out, K={k1}, incl. preprocessing)",
                 "value": time.perf_counter() - t0, "unit": "s"})

    # Offline synthesis real-time factor, K = 20 per-action model trained on all performers.
    model = {e.action: e.model for e in t2}
    extra: dict = {"corpus": str(corpus)}
    with threadpool_limits(1):
        for name, opts in (("avhmm", PAPER), ("avhmm+", plus_options())):
            secs, dur, errs = 0.0, 0.0, []
            for t in test:
                syn = Synthesizer(model[t.action], prep, opts)
                t0 = time.perf_counter()
                X = syn.synthesize(t.A)
                secs += time.perf_counter() - t0
                dur += t.n_frames / 60.0
                errs.append(rms_mm(X, t.X))
            rows.append({"what": f"offline synthesis RTF, {name}, K={k2} (target <= 0.02)",
                         "value": secs / dur, "unit": "x", "mean_rms_mm": float(np.mean(errs))})

        # Beam pruning: what it saves and what it costs, on the paper's search.
        sample = test[: max(4, len(test) // 8)]
        exact = {t.take_id: Synthesizer(model[t.action], prep, PAPER).synthesize(t.A) for t in sample}
        P = max(len(model[a].partition(k)) for a in model for k in range(k2))
        extra["largest_partition"] = P
        for beam in (16, 64, 256):
            opts = SynthOptions(beam=beam)
            secs, gap, err = 0.0, [], []
            for t in sample:
                syn = Synthesizer(model[t.action], prep, opts)
                t0 = time.perf_counter()
                X = syn.synthesize(t.A)
                secs += time.perf_counter() - t0
                gap.append(rms_mm(X, exact[t.take_id]))
                err.append(rms_mm(X, t.X) - rms_mm(exact[t.take_id], t.X))
            dur = sum(t.n_frames for t in sample) / 60.0
            rows.append({"what": f"paper search with beam {beam} (largest partition {P})",
                         "value": secs / dur, "unit": "x RTF", "rms_gap_to_exact_mm": float(np.mean(gap)),
                         "rms_change_mm": float(np.mean(err))})

        # The low-level step alone as partitions grow (d = the PCA size).
        d = prep.n_components_
        for p in (100, 1000, 10000):
            prev, cur = rng.normal(size=(p, d)), rng.normal(size=(p, d))
            acc, un = rng.random(p), rng.random(p)
            reps = 20 if p <= 1000 else 2
            sec = _time(lambda: viterbi.candidate_step(acc, prev, un, cur, 1.0), reps)
            rows.append({"what": f"low-level step, P={p}, d={d}", "value": 1e3 * sec, "unit": "ms/frame"})

        # Fixed-lag per-frame cost (the live path's budget is <= 5 ms at p95 at 60 fps).
        t = test[0]
        for name, opts in (("avhmm", PAPER), ("avhmm+", plus_options())):
            fl = FixedLagSynthesizer(model[t.action], prep, lag=12, options=opts)
            per = []
            for a in np.concatenate([t.A] * 3):
                t0 = time.perf_counter()
                fl.push(a)
                per.append(time.perf_counter() - t0)
            rows.append({"what": f"fixed-lag push, {name}, lag 12, K={k2}", "value": 1e3 * float(
                np.percentile(per, 95)), "unit": "ms p95", "p50_ms": 1e3 * float(np.median(per))})

    # Model file size and the arrays' memory.
    m = model[test[0].action]
    path = save_model(tmp / "model.npz", m, prep, {"name": "bench"})
    rows.append({"what": f"model file on disk (K={k2}, {len(m.train_visual_)} training frames)",
                 "value": path.stat().st_size / 1e6, "unit": "MB"})
    rows.append({"what": "model arrays in memory", "value": sum(a.nbytes for a in m.to_arrays().values()) / 1e6,
                 "unit": "MB"})
    return report("bench_synth", rows, {**extra, "quick": args.quick,
                                        "note": "shared 2-core machine: timings are pessimistic"},
                  out_dir=args.out_dir)


if __name__ == "__main__":
    main()
