"""One recipe of the default action classifier on the real clips, over world seeds (issue 9):
what ``nsa replay`` with no profile would choose on ``../shared/data/nonverbal``'s 80
laugh/cry/sneeze/yawn clips (``tools/real_voices.py``'s ``measure``: segmented as replay does,
the first animated event's action, the world-adapted default bank's audio) when its classifier
is ``train_bank_classifier(bank, augment=..., seed=s)`` for each world seed ``s`` (120 speakers
+ the bank's takes). A measurement, never a selection: the recipe is chosen on synthetic shifts
first (``tools/cross_synth.py``; docs/results/cross_synth.md's pre-registered rule). Prints JSON.
``--world-version``: a world that is not (yet) the shipped one, for both the classifier's world
and the default bank's world adaptation, as they would be if ``WORLD_VERSION`` were bumped (run
it only after that world qualified on synthetic data: docs/results/real_voices.md). ``--crops``: cut
copies of the world takes (``nsa.corpus.crops.CROP_VARIANTS``; run only the variant a rule chose on
synthetic data: docs/results/real_voices.md "Session 23: Y, round 2").

    .venv/bin/python tools/real_recipe.py [--augment time,spectral] [--seeds 0,1,2] [--world-version 6] [--crops v1]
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--folder", default=str(ROOT.parent / "shared" / "data" / "nonverbal"))
    ap.add_argument("--augment", default="", help="comma-separated augmentations (none: the shipped recipe)")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--world-version", type=int, default=None, help="voice world version (default: the shipped one)")
    ap.add_argument("--crops", default="none", help="cut copies of the world takes (nsa.corpus.crops.CROP_VARIANTS)")
    args = ap.parse_args(argv)
    from real_voices import _clips, measure

    from nsa.corpus.crops import CROP_VARIANTS
    from nsa.corpus.voice_world import WORLD_VERSION, WORLD_VERSIONS
    from nsa.hmm.bank_classifier import train_bank_classifier
    from nsa.hmm.train import default_bank
    from nsa.hmm.world_bank import world_adapted
    from nsa.io.audio import load_audio
    from nsa.live.config import LiveConfig
    from nsa.markers import ACTIONS
    from nsa.parallel import bound_thread_pools

    if args.world_version is not None and args.world_version not in WORLD_VERSIONS:
        ap.error(f"--world-version {args.world_version}: expected one of {WORLD_VERSIONS}")
    if args.crops not in CROP_VARIANTS:
        ap.error(f"--crops {args.crops}: expected one of {sorted(CROP_VARIANTS)}")
    version = args.world_version or WORLD_VERSION
    bound_thread_pools()
    t0 = time.perf_counter()
    load0 = os.getloadavg()
    augment = tuple(a for a in args.augment.split(",") if a)
    bank = default_bank()
    wbank = world_adapted(bank, version=version)
    detect = dict(LiveConfig.load().detect)
    folder = Path(args.folder)
    rows = [r for r in _clips(folder) if r["label"] in ACTIONS]
    every = [(load_audio(folder / r["file"], bank.sr).samples, r["label"]) for r in rows]
    per: dict[str, Any] = {}
    for s in (int(x) for x in args.seeds.split(",")):
        clf = train_bank_classifier(bank, augment=augment, seed=s, version=version, crops=CROP_VARIANTS[args.crops])
        per[str(s)] = measure(wbank, every, clf, detect)
        print(s, json.dumps({k: per[str(s)][k] for k in ("accuracy", "ood_fraction", "recall")}), flush=True)
    acc = [m["accuracy"] for m in per.values()]
    res = {"augment": list(augment), "crops": args.crops, "world_version": version, "clips": len(every), "seeds": per,
           "accuracy_mean": float(np.mean(acc)), "accuracy_sd": float(np.std(acc, ddof=1)) if len(acc) > 1 else 0.0,
           "ood_mean": float(np.mean([m["ood_fraction"] for m in per.values()])),
           "seconds": time.perf_counter() - t0, "load_average": {"start": load0, "end": os.getloadavg()}}
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
