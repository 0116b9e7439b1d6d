"""Voice worlds 6, 7, 8 and 9's synthetic qualification (issue 9; docs/results/real_voices.md, "Session 5
(session 20): V, world 6", "Session 21: W, world 7", "... world 8" and "... world 9"): on the same held-out world speakers' takes of world versions,
with their recording channel (``--clean``: without), the harmonic-comb depth of voiced frames (cepstral peak
prominence, ``tools/spectral_dynamics.py``'s ``frame_cpp``) and the lag-8 spectral change
(its ``pair_table``'s |c(t+8) - c(t)|), per action: pooled median and per-take 5-95 % ranges.
No real data is read.

    .venv/bin/python tools/world_source.py [--speakers 20] [--first 200] [--seed 0] [--versions 4,7] [--clean]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

MIN_VOICED = 5  # a take's median voiced CPP needs at least this many voiced pairs


def take_stats(version: int, index: int, action: str, seed: int, channel: bool = True) -> dict[str, Any]:
    """CPP of the voiced pairs and the lag-1/8 change of one world take (``spectral_dynamics``)."""
    from spectral_dynamics import LAGS, SR, pair_table

    from nsa.classify import default_features
    from nsa.corpus.voice_world import world_take

    x = world_take(index, action, 1, seed, SR, channel=channel, version=version)[0].astype(float)
    t = pair_table(x, SR, default_features())
    lag = t["lag_dc"][0]
    return {"cpp_voiced": t["cpp"][t["voiced"]].tolist(), "lag1": float(lag[LAGS.index(1)]),
            "lag8": float(lag[LAGS.index(8)])}


def summary(takes: list[dict[str, Any]]) -> dict[str, Any]:
    pooled = np.concatenate([np.asarray(t["cpp_voiced"]) for t in takes] + [np.zeros(0)])
    per_take = [float(np.median(t["cpp_voiced"])) for t in takes if len(t["cpp_voiced"]) >= MIN_VOICED]
    lag8 = np.array([t["lag8"] for t in takes])
    lag8 = lag8[np.isfinite(lag8)]
    q = (lambda v: [float(x) for x in np.percentile(v, [5, 95])] if len(v) else None)
    return {"takes": len(takes), "voiced_pairs": int(len(pooled)),
            "cpp_voiced_median": float(np.median(pooled)) if len(pooled) else None,
            "cpp_take_median_q5_q95": q(per_take), "takes_with_voicing": len(per_take),
            "lag1_mean": float(np.nanmean([t["lag1"] for t in takes])),
            "lag8_mean": float(np.mean(lag8)) if len(lag8) else None, "lag8_q5_q95": q(lag8)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--speakers", type=int, default=20)
    ap.add_argument("--first", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--versions", default="4,7")
    ap.add_argument("--clean", action="store_true", help="the takes without their recording channel")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from nsa.markers import ACTIONS
    from nsa.parallel import bound_thread_pools

    bound_thread_pools()
    t0, load0 = time.perf_counter(), os.getloadavg()
    res: dict[str, Any] = {"seed": args.seed, "speakers": f"{args.first}-{args.first + args.speakers - 1}",
                           "channel": not args.clean, "versions": {}}
    for v in (int(x) for x in args.versions.split(",")):
        keys = [(i, a) for i in range(args.first, args.first + args.speakers) for a in ACTIONS]
        out = [take_stats(v, i, a, args.seed, not args.clean) for i, a in keys]
        per: dict[str, dict[str, Any]] = {a: summary([o for (_, b), o in zip(keys, out) if b == a]) for a in ACTIONS}
        per["all"] = summary(out)
        res["versions"][str(v)] = per
        for a, r in per.items():
            print(f"world {v} {a:6s} CPP voiced median {r['cpp_voiced_median']} "
                  f"take q5-q95 {r['cpp_take_median_q5_q95']}"
                  f" | lag1 {r['lag1_mean']:.2f} lag8 {r['lag8_mean']} q5-q95 {r['lag8_q5_q95']}", flush=True)
    res["seconds"], res["load_average"] = time.perf_counter() - t0, {"start": load0, "end": os.getloadavg()}
    if args.out:
        from nsa.io.atomic import write_text

        write_text(Path(args.out), json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
