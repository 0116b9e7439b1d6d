"""Foundation benchmark: corpus generation (time, size), import + preprocessing of the corpus,
MFCC batch and streaming cost.

    python bench/bench_corpus.py            # the full default corpus (8 x 4 x 8 = 256 takes)
    python bench/bench_corpus.py --quick    # 2 performers x 2 takes

Timings are wall-clock on whatever else the machine is doing; compare rows within one run.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report  # noqa: E402


def _size_mb(folder: Path) -> float:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) / 1e6


def _quality(takes: list, prep) -> dict:
    """What preprocessing achieved on this corpus (not timings): head motion before/after
    alignment, alignment residual, identity residual, PCA size and reconstruction error."""
    from nsa.markers import RIGID_MARKERS, indices
    from nsa.prep.align import head_motion_spread

    rigid = indices(RIGID_MARKERS)
    before, after, recon, motion = [], [], [], []
    for tk in takes:
        aligned, _ = prep.align(tk.markers)
        before.append(head_motion_spread(tk.markers, rigid))
        after.append(head_motion_spread(aligned, rigid))
        X = aligned + prep.offset_for(tk.performer)[None]
        Xr = prep.inverse(prep.pca_.transform(X.reshape(len(X), -1)))
        recon.append(((X - Xr) ** 2).sum(axis=2).ravel())
        motion.append(((X - prep.mean_face_) ** 2).sum(axis=2).ravel())
    out = {
        "skull_spread_before_mm_median": float(np.median(before)),
        "skull_spread_after_mm_median": float(np.median(after)),
        "skull_spread_after_mm_max": float(np.max(after)),
        "alignment_residual_mm_rms": prep.align_residual_mm_,
        "identity_residual_mm": prep.identity_residual_mm_,
        "pca_components": prep.n_components_,
        "pca_variance_kept": float(prep.pca_.explained_variance_ratio_.sum()),
        "reconstruction_rms_mm": float(np.sqrt(np.concatenate(recon).mean())),
        "motion_rms_about_mean_mm": float(np.sqrt(np.concatenate(motion).mean())),
    }
    for k, v in out.items():
        print(f"  {k}: {v:.4g}" if isinstance(v, float) else f"  {k}: {v}")
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2 performers x 2 takes")
    ap.add_argument("--performers", type=int)
    ap.add_argument("--takes", type=int)
    ap.add_argument("--workers", type=int, default=2, help="processes for the full build (--quick: 1 and this)")
    ap.add_argument("--out-dir", default="out/bench")
    args = ap.parse_args(argv)

    from nsa.corpus import make_corpus
    from nsa.dataset import Dataset
    from nsa.features import StreamingMfcc, mfcc
    from nsa.prep.pipeline import Preprocessor

    performers = args.performers or (2 if args.quick else 8)
    takes = args.takes or (2 if args.quick else 8)
    rows: list[dict] = []
    work = Path(tempfile.mkdtemp(prefix="nsa-bench-corpus-"))
    try:
        timings = {}
        for workers in sorted({1, args.workers}) if args.quick else [args.workers]:
            t0, c0 = time.perf_counter(), time.process_time()
            out = make_corpus(work / f"corpus-w{workers}", performers=performers, takes=takes, seed=0,
                              workers=workers)
            # CPU time is only ours to see when the work ran in this process.
            timings[workers] = (time.perf_counter() - t0, time.process_time() - c0 if workers == 1 else None)
        ds = Dataset.load(out)
        audio_s = sum(t["frames"] for t in ds.meta["takes"]) / 60.0
        for workers, (secs, cpu) in timings.items():
            row = {"step": f"make_corpus (workers={workers})", "takes": len(ds), "seconds": secs,
                   "x_realtime": audio_s / secs, "size_mb": _size_mb(out)}
            if cpu is not None:
                row["cpu_seconds"] = cpu
            rows.append(row)

        t0, c0 = time.perf_counter(), time.process_time()
        loaded = ds.load_takes()
        t_load = time.perf_counter() - t0
        rows.append({"step": "import (WAV + C3D, gap fill)", "takes": len(loaded), "seconds": t_load,
                     "x_realtime": audio_s / t_load, "cpu_seconds": time.process_time() - c0})
        t0, c0 = time.perf_counter(), time.process_time()
        prep = Preprocessor().fit(loaded)
        t_fit = time.perf_counter() - t0
        rows.append({"step": f"Preprocessor.fit ({prep.n_components_} PCs)", "takes": len(loaded),
                     "seconds": t_fit, "x_realtime": audio_s / t_fit, "cpu_seconds": time.process_time() - c0})
        t0 = time.perf_counter()
        for tk in loaded:
            prep.transform(tk.markers, tk.performer)
        t_tr = time.perf_counter() - t0
        quality = _quality(loaded, prep)
        rows.append({"step": "Preprocessor.transform", "takes": len(loaded), "seconds": t_tr,
                     "x_realtime": audio_s / t_tr})
        t0 = time.perf_counter()
        for tk in loaded:
            mfcc(tk.audio, tk.sr, tk.fps)
        t_mf = time.perf_counter() - t0
        rows.append({"step": "mfcc (batch)", "takes": len(loaded), "seconds": t_mf, "x_realtime": audio_s / t_mf})

        # Streaming in 10 ms blocks (480 samples at 48 kHz), as a live callback would deliver.
        x = loaded[0].audio
        s = StreamingMfcc(48000, 60)
        t0 = time.perf_counter()
        n_out = 0
        for i in range(0, x.size, 480):
            n_out += s.push(x[i:i + 480]).shape[0]
        t_st = time.perf_counter() - t0
        t0 = time.perf_counter()
        mfcc(x, 48000, 60)
        t_b = time.perf_counter() - t0
        rows.append({"step": "mfcc streaming, 10 ms blocks", "takes": 1, "seconds": t_st,
                     "x_realtime": (x.size / 48000) / t_st, "us_per_frame": 1e6 * t_st / max(n_out, 1),
                     "vs_batch": t_st / t_b})
    finally:
        shutil.rmtree(work, ignore_errors=True)
    extra = {"performers": performers, "takes_per_action": takes, "audio_seconds": audio_s,
             "preprocessing": quality,
             "note": "wall-clock on a shared 2-core machine; compare rows within one run"}
    return report("bench_corpus", rows, extra, out_dir=args.out_dir)


if __name__ == "__main__":
    main()
