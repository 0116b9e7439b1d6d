"""How fast the voice world's spectra change, per action and across speakers (issue 9; docs/results/
real_voices.md, "Session 5"): the statistics last session found real voices outside the world on.

For each world version of ``--versions``, ``--speakers`` speakers from index ``--first`` on (held
out from the default classifier's 0-119) x one take of each action, each cut to its event as the
classifier's training is (``event_span``), through the default bank's front end. Per take, over
the frames within 10 dB of the event's peak:

* ``dc``: the mean |delta c| per frame and cepstral coefficient (c1-c12, first differences);
* ``flux``: the mean spectral flux (the norm of the +-2-frame regression delta of c1-c12, as
  ``nsa.classify_features`` computes it).

Printed and written (``--out``) per version and action: the mean and the 5/50/95 % quantiles over
takes, and the 5-95 % width. ``--clean``: the same takes without the recording channel (what the
synthesiser itself makes; generated here, in one process). No real data is read.

    .venv/bin/python tools/world_dynamics.py [--versions 4 5] [--speakers 60] [--first 200] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

LOUD_DB = 10.0  # frames this close to the event's peak (as last session's diagnosis measured)


def take_dynamics(A: np.ndarray) -> dict[str, float]:
    """``dc`` and ``flux`` (module docstring) of one event's front-end frames ``A``."""
    from nsa.classify_features import _delta

    e = A[:, 0] * 10 / np.log(10)
    loud = e >= e.max() - LOUD_DB
    both = loud[1:] & loud[:-1]
    dc = np.abs(np.diff(A[:, 1:13], axis=0))[both].mean() if both.any() else 0.0
    flux = np.linalg.norm(_delta(A)[:, 1:13], axis=1)[loud].mean()
    return {"dc": float(dc), "flux": float(flux)}


def summary(values: list[float]) -> dict[str, float]:
    q5, q50, q95 = np.percentile(values, [5, 50, 95])
    return {"mean": float(np.mean(values)), "q5": float(q5), "q50": float(q50), "q95": float(q95),
            "width": float(q95 - q5), "n": len(values)}


def clean_clips(actions: tuple[str, ...], bank: Any, speakers: range, seed: int,
                version: int) -> tuple[list[np.ndarray], list[str]]:
    """(event frames, action) of ``speakers``' takes without the recording channel."""
    from nsa.corpus.voice_world import world_take
    from nsa.hmm.bank_classifier import event_span
    from nsa.hmm.takes import audio_features

    X, y = [], []
    for i in speakers:
        for a in actions:
            audio, _ = world_take(i, a, 1, seed, bank.sr, channel=False, version=version)
            X.append(event_span(audio_features(audio, bank.sr, bank.fps, bank.features)))
            y.append(a)
    return X, y


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--versions", type=int, nargs="+", default=[4, 5])
    ap.add_argument("--speakers", type=int, default=60)
    ap.add_argument("--first", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--clean", action="store_true", help="without the recording channel")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    from nsa.hmm.bank_classifier import bank_actions, world_clips
    from nsa.hmm.train import default_bank
    from nsa.parallel import bound_thread_pools

    bound_thread_pools()
    bank = default_bank()
    acts = bank_actions(bank)
    res: dict = {"speakers": f"{args.first + 1}-{args.first + args.speakers}", "seed": args.seed,
                 "loud_db": LOUD_DB, "channel": not args.clean, "versions": {}}
    for v in args.versions:
        X, y = (clean_clips(acts, bank, range(args.first, args.first + args.speakers), args.seed, v) if args.clean else
                world_clips(acts, bank.sr, bank.fps, bank.features, args.speakers, args.seed, args.jobs,
                            args.first, version=v)[:2])
        per = [(lab, take_dynamics(A)) for A, lab in zip(X, y)]
        res["versions"][str(v)] = {a: {k: summary([d[k] for lab, d in per if lab == a]) for k in ("dc", "flux")}
                                   for a in acts}
        for a in acts:
            r = res["versions"][str(v)][a]
            print(f"world {v} {a:6s} " + "  ".join(
                f"{k} mean {r[k]['mean']:5.2f} q5-q95 {r[k]['q5']:5.2f}-{r[k]['q95']:5.2f} (width {r[k]['width']:4.2f})"
                for k in ("dc", "flux")), flush=True)
    if args.out:
        from nsa.io.atomic import write_text

        write_text(Path(args.out), json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
