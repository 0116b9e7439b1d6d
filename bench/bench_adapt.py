"""`nsa adapt` time (issue 9): MAP adaptation of the default bank's audio side to new voices.

Clips: takes of performers the default bank never heard (P09, P10 of the default corpus seed,
every action, through the corpus's recording channel), as a user's folder-per-label recordings
would be. Timed with one BLAS thread, as the CLI runs (``NSA_THREADS``). Rows: the whole
adaptation (every model, ``N_ITER`` EM passes), and one clip's state posteriors by the
forward-backward ``nsa adapt`` uses (hmmlearn's compiled ``_hmmc``) against the per-frame
Python loop it replaced, as a ratio in the same run.

    python bench/bench_adapt.py [--quick] [--bank BANK]
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from _report import report


def _loop_posteriors(model: Any, A: np.ndarray) -> np.ndarray:
    """The forward-backward ``nsa adapt`` ran before (a Python loop over frames): the baseline."""
    from scipy.special import logsumexp

    lb = model.audio_log_frameprob(A)
    ls, lt = model.log_params()
    T, K = lb.shape
    fwd, bwd = np.empty((T, K)), np.zeros((T, K))
    fwd[0] = ls + lb[0]
    for t in range(1, T):
        fwd[t] = logsumexp(fwd[t - 1][:, None] + lt, axis=0) + lb[t]
    for t in range(T - 2, -1, -1):
        bwd[t] = logsumexp(lt + (lb[t + 1] + bwd[t + 1])[None, :], axis=1)
    g = fwd + bwd
    return np.exp(g - logsumexp(g, axis=1, keepdims=True))


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bank", help="bank file (default: the default bank)")
    ap.add_argument("--quick", action="store_true", help="one take per action and performer")
    args = ap.parse_args(argv)
    from threadpoolctl import threadpool_limits

    from nsa.corpus.make import TakeSpec, generate_take
    from nsa.hmm.adapt import N_ITER, adapt_bank_features, state_posteriors
    from nsa.hmm.bank import Bank
    from nsa.hmm.train import default_bank
    from nsa.markers import ACTIONS

    threadpool_limits(int(os.environ.get("NSA_THREADS", "1")))
    load0 = os.getloadavg()
    bank = Bank.load(args.bank) if args.bank else default_bank()
    takes = range(1, 2 if args.quick else 4)
    clips = []
    for perf in (8, 9):
        for action in ACTIONS:
            for take in takes:
                audio = generate_take(TakeSpec(perf, action, take, 0, 60, 48000, 0.3, 1.5))[0]
                clips.append((bank.audio_features(np.asarray(audio, dtype=float)), action))
    frames = sum(len(A) for A, _ in clips)
    t0 = time.perf_counter()
    adapt_bank_features(bank, clips)
    whole = time.perf_counter() - t0
    model = next(iter(bank.entries.values())).model
    A = max((a for a, _ in clips), key=len)
    timing = {}
    for label, fn in (("python loop (before)", _loop_posteriors), ("hmmlearn _hmmc (now)", state_posteriors)):
        reps = []
        for _ in range(3):
            t = time.perf_counter()
            fn(model, A)
            reps.append(time.perf_counter() - t)
        timing[label] = min(reps)
    base = timing["python loop (before)"]
    rows = [{"what": f"nsa adapt: {len(bank)} models x {len(clips)} clips ({frames} frames), {N_ITER} EM passes",
             "seconds": whole, "ms_per_model_clip": 1e3 * whole / (len(bank) * len(clips)), "ratio": ""}]
    rows += [{"what": f"one clip's posteriors ({len(A)} frames, K={model.n_states}): {k}", "seconds": v,
              "ms_per_model_clip": 1e3 * v, "ratio": v / base} for k, v in timing.items()]
    return report("adapt", rows, {"load_average": {"start": load0, "end": os.getloadavg()},
                                  "threads": os.environ.get("NSA_THREADS", "1"), "seed": 0})


if __name__ == "__main__":
    main()
