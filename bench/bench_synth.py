"""Synthesis-core benchmark: training time of the paper's experiments (T1, T2, one T3 fold),
offline synthesis real-time factor for a K = 20 per-action model, the low-level step's cost as
partitions grow (and what a beam costs in accuracy), the fixed-lag per-frame cost, and the size
of a model file; and issue 11's offline targets: ``nsa synth`` of a 30 s clip with the default
bank (wall, and its pieces in this process), and the paper's exact search on a capture where one
state holds half the frames (bench/bench_latency.py's ``half_state_takes``) against the uncut
full product.

    python bench/bench_synth.py            # the default corpus (8 performers x 4 actions x 8 takes)
    python bench/bench_synth.py --quick    # 3 performers x 3 takes, small K
    python bench/bench_synth.py --only offline exact   # just issue 11's rows
    python bench/bench_synth.py --only core            # the synthesis rows without T1/T3 training

Timings are wall-clock on a shared 2-core machine; compare rows within one run.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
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
    ap.add_argument("--only", nargs="+", choices=SECTIONS, default=list(SECTIONS))
    args = ap.parse_args(argv)
    rows: list[dict] = []
    extra: dict = {}
    if "offline" in args.only:
        rows += offline_rows(extra, args.quick)
    if "exact" in args.only:
        rows += exact_rows(extra, args.quick)
    if "core" in args.only or "train" in args.only:
        rows += core_rows(extra, args)
    return report("bench_synth", rows, {**extra, "quick": args.quick, "sections": args.only,
                                        "note": "shared 2-core machine: timings are pessimistic"},
                  out_dir=args.out_dir)


# offline, exact: issue 11's rows; core: T2 training, synthesis RTF, beams, the low-level step,
# fixed lag, file size; train: T1 and one T3 fold's training time as well
SECTIONS = ("offline", "exact", "core", "train")


def core_rows(extra: dict, args: argparse.Namespace) -> list[dict]:
    """Training times, synthesis RTF at K = 20, beams, the low-level step, fixed lag, file size."""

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
    if "train" in args.only:
        t0 = time.perf_counter()
        fit_models(train, "person-action", {**params, "n_states": k1}, args.jobs)
        rows.append({"what": f"train T1 ({len({(t.performer, t.action) for t in train})} models, K={k1})",
                     "value": time.perf_counter() - t0, "unit": "s"})
    t0 = time.perf_counter()
    t2 = fit_models(train, "action", {**params, "n_states": k2}, args.jobs)
    rows.append({"what": f"train T2 ({len(t2)} models, K={k2})", "value": time.perf_counter() - t0,
                 "unit": "s"})
    if "train" in args.only:
        held = ds.performers[0]
        others = [t for t in raw if t.performer != held]
        t0 = time.perf_counter()
        fold_prep = fit_preprocessor(others)
        fit_models(prepare_takes(others, fold_prep, cfg), "person-action", {**params, "n_states": k1},
                   args.jobs)
        rows.append({"what": f"train one T3 fold ({held} out, K={k1}, incl. preprocessing)",
                     "value": time.perf_counter() - t0, "unit": "s"})

    # Offline synthesis real-time factor, K = 20 per-action model trained on all performers; the
    # full audio context (context_dims 0, avhmm+ before issue 10/11's reduced one) for the ratio.
    model = {e.action: e.model for e in t2}
    extra["corpus"] = str(corpus)
    with threadpool_limits(1):
        for name, opts in (("avhmm", PAPER), ("avhmm+", plus_options()),
                           ("avhmm+ full audio context (context_dims 0)",
                            replace(plus_options(), context_dims=0))):
            secs, cpu, dur, errs = 0.0, 0.0, 0.0, []
            for t in test:
                syn = Synthesizer(model[t.action], prep, opts)
                t0, c0 = time.perf_counter(), time.process_time()
                # the head-frame face, as nsa eval scores it (synthesize() poses it by the head)
                X = syn.synthesize_frames(t.A).markers
                secs += time.perf_counter() - t0
                cpu += time.process_time() - c0
                dur += t.n_frames / 60.0
                errs.append(rms_mm(X, t.X))
            rows.append({"what": f"offline synthesis RTF, {name}, K={k2} (target <= 0.01)",
                         "cpu_rtf": cpu / dur,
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

        # The bounded step (used where P x P > viterbi._BLOCK) forced on every step of the
        # paper's search on the shipped T2 models: the same output as the full product?
        block = viterbi._BLOCK
        viterbi._BLOCK = 0
        try:
            gaps = [rms_mm(Synthesizer(model[t.action], prep, PAPER).synthesize(t.A), exact[t.take_id])
                    for t in sample]
        finally:
            viterbi._BLOCK = block
        rows.append({"what": f"paper search, bounded step forced on every frame ({len(sample)} takes)",
                     "value": float(np.max(gaps)), "unit": "mm max RMS gap to the full product",
                     "largest_partition": P})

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
    return rows


def _wall(cmd: list[str], repeat: int) -> tuple[list[float], list[float]]:
    """Wall and CPU (user + system) seconds of each run of ``cmd``: on a loaded machine the CPU
    time is what the wall time would be on a free core."""
    import resource
    import subprocess

    walls, cpus = [], []
    for _ in range(repeat):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        walls.append(time.perf_counter() - t0)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpus.append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
        if p.returncode:
            raise RuntimeError(f"{' '.join(cmd)} failed: {p.stderr[-400:]}")
    return walls, cpus


def offline_rows(extra: dict, quick: bool) -> list[dict]:
    """``nsa synth`` of a 30 s clip with the default bank: wall time of the command (the cached
    bank as it is, and re-saved in the current file format), then its pieces in this process
    (one BLAS thread, as the command runs), and the output's SHA-256 (the same before and after
    the speed-ups: docs/results/offline_speed.md)."""
    import hashlib
    import subprocess

    from threadpoolctl import threadpool_limits

    from bench_latency import make_stream
    from nsa.hmm.bank import BANK_FILE, Bank
    from nsa.hmm.synth import options_for
    from nsa.corpus import default_corpus
    from nsa.hmm.train import default_bank, default_bank_folder
    from nsa.io.audio import load_audio, save_audio
    from nsa.io.mocap import Motion, write_motion
    from nsa.markers import MARKER_NAMES

    bank = default_bank()
    cached = default_bank_folder(Path(default_corpus())) / BANK_FILE
    tmp = Path(tempfile.mkdtemp(prefix="nsa-bench-offline-"))
    stored = bank.save(tmp / "bank")
    sig, _ = make_stream(30.0, bank.sr, int(bank.fps))
    wav = tmp / "clip30.wav"
    save_audio(wav, sig, bank.sr)
    rows: list[dict] = []
    repeat = 1 if quick else 3
    walls, cpus = _wall([PY, "-c", "pass"], repeat)
    rows.append({"what": "python -c pass", "value": float(np.median(walls)), "unit": "s wall",
                 "cpu_s": float(np.median(cpus))})
    outs = {}
    for label, file in (("cached bank file", cached), ("bank re-saved (stored, this version)", stored)):
        out = tmp / f"{len(outs)}.csv"
        walls, cpus = _wall([PY, "-m", "nsa.cli", "-q", "synth", str(file), str(wav), "-o", str(out),
                             "--force"], repeat)
        outs[label] = hashlib.sha256(out.read_bytes()).hexdigest()
        rows.append({"what": f"nsa synth, 30 s clip, default bank, avhmm+ ({label})",
                     "value": float(np.median(walls)), "unit": "s wall", "target": "<= 1.5",
                     "cpu_s": float(np.median(cpus)), "runs": [round(w, 2) for w in walls],
                     "file_MB": round(file.stat().st_size / 1e6, 1)})
    extra["synth_csv_sha256"] = outs
    probe = ("import time; t, c = time.perf_counter(), time.process_time(); import nsa.app.synthesize; "
             "print(time.perf_counter() - t, time.process_time() - c)")
    imp = [[float(x) for x in subprocess.run([PY, "-c", probe], capture_output=True, text=True,
                                             cwd=ROOT).stdout.split()] for _ in range(repeat)]
    rows.append({"what": "import nsa.app.synthesize (numpy, scipy parts, soundfile, hmm)",
                 "value": float(np.median([w for w, _ in imp])), "unit": "s",
                 "cpu_s": float(np.median([c for _, c in imp]))})
    pieces: dict[str, tuple[float, float]] = {}

    def timed(what: str, fn):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        pieces[what] = (time.perf_counter() - t0, time.process_time() - c0)
        return out

    with threadpool_limits(1):
        b = timed("load the bank (32 models, every array hash verified)", lambda: Bank.load(stored))
        timed("load the cached (deflated) bank file", lambda: Bank.load(cached))
        A = timed("read audio + front end (MFCC)", lambda: b.audio_features(load_audio(wav, b.sr).samples))
        name, _ = timed("score 32 models (batched forward)", lambda: b.select(A))
        timed("score 32 models one by one (as before)", lambda: [b.model(n).score(A) for n in b.names])
        X = timed("avhmm+ synthesis (K=10 model)",
                  lambda: b.synthesizer(name, options_for("avhmm+")).synthesize(A))
        timed("avhmm+ synthesis, full audio context (context_dims 0)",
              lambda: b.synthesizer(name, replace(options_for("avhmm+"), context_dims=0)).synthesize(A))
        timed("write the CSV", lambda: write_motion(tmp / "m.csv", Motion(MARKER_NAMES, X, b.fps)))
    for what, (wall, cpu) in pieces.items():
        rows.append({"what": f"  {what}", "value": wall, "unit": "s", "cpu_s": cpu})
    return rows


def exact_rows(extra: dict, quick: bool) -> list[dict]:
    """The paper's exact search on a model where one state holds about half the training frames,
    on the 1 s window that visits that state most (the worst case): the default (exact, the
    bounded step) against the uncut full product (``viterbi._BLOCK`` raised so every step is
    the full product), on the first ``n_full`` frames the full product can afford, and the
    default on the whole window."""
    from threadpoolctl import threadpool_limits

    from bench_latency import half_state_takes
    from nsa.hmm import viterbi
    from nsa.hmm.avhmm import AVHMM
    from nsa.hmm.synth import PAPER, Synthesizer
    from nsa.research.evaluate import rms_mm

    takes, prep = half_state_takes(quick)
    rows: list[dict] = []
    with threadpool_limits(1):
        model = AVHMM(n_states=10, n_restarts=1).fit([t.V for t in takes], [t.A for t in takes])
        sizes = [len(model.partition(k)) for k in range(model.n_states)]
        big = int(np.argmax(sizes))
        A_all = np.concatenate([t.A for t in takes[:40]])
        hits = (model.decode(A_all) == big).astype(float)
        n = 60
        start = int(np.argmax(np.convolve(hits, np.ones(n), "valid")))
        A = A_all[start:start + n]
        info = {"train_frames": int(sum(sizes)), "largest_partition": int(max(sizes)),
                "partition_sizes": sizes, "clip_frames": n,
                "clip_frames_in_largest": int(hits[start:start + n].sum())}
        syn = Synthesizer(model, prep, PAPER)
        t0, c0 = time.perf_counter(), time.process_time()
        X = syn.synthesize(A)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        rows.append({"what": f"exact avhmm, state with {max(sizes)} of {sum(sizes)} frames, 1 s worst window",
                     "value": wall / (n / 60.0), "unit": "x real time (wall)", "target": "<= 1",
                     "cpu_x_real_time": cpu / (n / 60.0), "capped_frames": syn.capped_frames})
        n_full = 3 if quick else 5
        block = viterbi._BLOCK
        viterbi._BLOCK = 1 << 62
        try:
            t0 = time.perf_counter()
            X_full = Synthesizer(model, prep, PAPER).synthesize(A[:n_full])
            full_s = time.perf_counter() - t0
        finally:
            viterbi._BLOCK = block
        X_short = Synthesizer(model, prep, PAPER).synthesize(A[:n_full])
        gap = rms_mm(X_short, X_full)
        rows.append({"what": f"uncut full product, first {n_full} frames of that window",
                     "value": full_s / (n_full / 60.0), "unit": "x real time (wall)",
                     "gap_rms_mm": gap, "gap_max_mm": float(np.linalg.norm(X_short - X_full, axis=-1).max())})
    extra["exact_half_state"] = {**info, "wall_s": wall, "cpu_s": cpu, "uncut_frames": n_full,
                                 "uncut_s": full_s, "gap_rms_mm": gap,
                                 "output_finite": bool(np.isfinite(X).all())}
    return rows


if __name__ == "__main__":
    main()
