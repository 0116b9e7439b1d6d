"""A phone's capture processing (automatic gain control, noise suppression; ``nsa.corpus.capture``)
and the default classifier (issue 9, real yawns and cries; docs/results/real_voices.md
"Session 23: Y"). No real data is read.

``diagnose --stage S``: the shipped default classifier (as cached: trained without it) on held-out
world speakers (``--first`` on, ``--held-out`` of them, seed 0, one take of each action), each take
rendered twice, with the shipped channel and with the same channel plus stage S on every
channelled take (odds 1): the confusion both ways, and the pre-registered verdict (``verdict``).

``trimmed`` (a diagnostic, not a candidate): the same classifier on the same held-out takes cut
as a user's clip may be (``CUTS``): to the sound (the front end then has no quiet before it to
learn its floor from), or to a 2-6 s clip that stops before a long sound ends or starts after it
began.

``checks --stage S``: the synthetic checks of a recipe whose world training takes get stage S at
odds ``--odds`` against the shipped recipe (none), as ``tools/world_dev.py`` trains (world speakers
1-120 + the bank's takes, argmax): S1 dev (held-out speakers, shipped channel), S2 the corpus
generator's unseen performers P09-P16 (``tools/cross_synth.py``'s ``unseen_corpus``), S3 the
speaker-disjoint 5-fold CV of the training clips (``nsa.research.classifier_cv``), and, for the
record, dev with the stage on every held-out take.

    .venv/bin/python tools/capture_checks.py diagnose --stage agc|ns|opus|all [--held-out 60] [--first 200]
    .venv/bin/python tools/capture_checks.py trimmed [--held-out 60] [--first 200]
    .venv/bin/python tools/capture_checks.py checks --stage agc|ns|opus [--odds 0.5]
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


def confusion(truth: list[str], pred: list[str], actions: tuple[str, ...]) -> dict[str, dict[str, int]]:
    """true action -> predicted label -> count (labels outside ``actions`` kept as they are)."""
    out: dict[str, dict[str, int]] = {}
    for t, p in zip(truth, pred):
        row = out.setdefault(t, {a: 0 for a in actions})
        row[p] = row.get(p, 0) + 1
    return out


def shares(conf: dict[str, dict[str, int]]) -> dict[str, dict[str, float]]:
    return {t: {p: n / max(1, sum(row.values())) for p, n in row.items()} for t, row in conf.items()}


def verdict(without: dict[str, dict[str, float]], with_stage: dict[str, dict[str, float]],
            points: float = 0.05) -> dict[str, Any]:
    """The pre-registered diagnosis (/tmp/nsa_coord/Y_capture.md, 00:18, 00:23 and 00:29 UTC): a stage
    matters when, with it, the share of yawns called sneeze rises by >= ``points``, or the share of cries called
    laugh or sneeze does."""
    yawn = with_stage["yawn"].get("sneeze", 0.0) - without["yawn"].get("sneeze", 0.0)
    cry = sum(with_stage["cry"].get(a, 0.0) - without["cry"].get(a, 0.0) for a in ("laugh", "sneeze"))
    return {"yawn_to_sneeze_rise": yawn, "cry_to_laugh_or_sneeze_rise": cry,
            "matters": bool(yawn >= points - 1e-12 or cry >= points - 1e-12)}


def capture(stage: str, odds: float) -> Any:
    """``nsa.corpus.capture.Capture`` with ``stage`` ("agc", "ns" or "opus"; "all": the three, as a
    phone's capture chain runs them together) at ``odds``."""
    from nsa.corpus.capture import Capture

    if stage == "all":
        return Capture(p_agc=odds, p_ns=odds, p_opus=odds)
    return Capture(**{f"p_{stage}": odds})


def _held(bank: Any, acts: tuple[str, ...], n: int, first: int, cap: Any, jobs: int):
    from nsa.hmm.bank_classifier import cached_world_clips

    return cached_world_clips(acts, bank.sr, bank.fps, bank.features, n, jobs, 0, first, capture=cap)


def diagnose(args: argparse.Namespace) -> dict[str, Any]:
    from nsa.hmm.bank_classifier import bank_actions, default_classifier
    from nsa.hmm.train import default_bank

    bank = default_bank()
    acts = bank_actions(bank)
    clf = default_classifier(bank)
    assert clf is not None
    res: dict[str, Any] = {}
    for name, p in (("shipped channel", 0.0), (f"channel + {args.stage}", 1.0)):
        X, y, _ = _held(bank, acts, args.held_out, args.first, capture(args.stage, p), args.jobs)
        pred = [clf.predict(A)[0] for A in X]
        conf = confusion(y, pred, acts)
        post = np.exp(np.array([clf.log_proba(A) for A in X]))
        mean_post = {t: {c: float(post[[v == t for v in y], k].mean()) for k, c in enumerate(clf.classes_)}
                     for t in acts}
        res[name] = {"accuracy": float(np.mean([a == b for a, b in zip(pred, y)])), "confusion": conf,
                     "shares": shares(conf), "mean_posterior": mean_post}
    res["verdict"] = verdict(res["shipped channel"]["shares"], res[f"channel + {args.stage}"]["shares"])
    return res


CUTS = ("sound", "first", "last")
CLIP_S = (2.0, 6.0)  # a clip's length for the "first"/"last" cuts (data/README.md's 2-6 s clips)
CUT_MARGIN_S = 0.3  # room noise kept before ("first") or after ("last") the sound (mine)


def cut_take(audio: np.ndarray, sr: int, on_s: float, off_s: float, cut: str, clip_s: float) -> np.ndarray:
    """``audio`` whose sound lies in ``on_s``-``off_s`` cut as ``cut`` (``CUTS``; ``_cut_clips``) with a
    clip of ``clip_s`` s for ``first`` and ``last``."""
    on, off, n, margin = int(on_s * sr), int(off_s * sr), int(clip_s * sr), int(CUT_MARGIN_S * sr)
    if cut == "sound":
        return audio[on:off]
    if cut == "first":
        return audio[max(0, on - margin):max(0, on - margin) + n]
    if cut == "last":
        end = min(len(audio), off + margin)
        return audio[max(0, end - n):end]
    raise ValueError(f"cut {cut!r}: expected one of {CUTS}")


def _cut_clips(index: int, actions: tuple[str, ...], sr: int, fps: float, features: Any, seed: int,
               cut: str) -> list[tuple[np.ndarray, str]]:
    """(event frames, action) of world speaker ``index``'s takes cut as ``cut`` says: ``sound``,
    the lead and trail room noise cut off; ``first``, a clip of U(``CLIP_S``) s from
    ``CUT_MARGIN_S`` before the sound (a recording stopped at its limit); ``last``, one ending
    ``CUT_MARGIN_S`` after it (a recording started late)."""
    from nsa.corpus.voice_world import world_take
    from nsa.hmm.bank_classifier import event_span
    from nsa.hmm.takes import audio_features
    from nsa.markers import ACTIONS

    out = []
    for action in actions:
        audio, info = world_take(index, action, 1, seed, sr)
        clip_s = float(np.random.default_rng([seed, index, ACTIONS.index(action), 0xC209]).uniform(*CLIP_S))
        clip = cut_take(audio, sr, info["lead_s"], info["duration_s"] - info["trail_s"], cut, clip_s)
        A = event_span(audio_features(clip, sr, fps, features))
        if len(A) >= 3:
            out.append((A.astype(np.float32), action))
    return out


def trimmed(args: argparse.Namespace) -> dict[str, Any]:
    from nsa.hmm.bank_classifier import bank_actions, default_classifier
    from nsa.hmm.train import default_bank
    from nsa.parallel import run_tasks

    bank = default_bank()
    acts = bank_actions(bank)
    clf = default_classifier(bank)
    assert clf is not None
    sets = {"as shipped (lead and trail noise)": _held(bank, acts, args.held_out, args.first, capture("agc", 0.0),
                                                       args.jobs)[:2]}
    idx = range(args.first, args.first + args.held_out)
    for cut, name in zip(CUTS, ("cut to the sound", "the first 2-6 s", "the last 2-6 s")):
        per = run_tasks([(_cut_clips, (i, acts, int(bank.sr), float(bank.fps), bank.features, 0, cut)) for i in idx],
                        args.jobs, f"world takes cut: {cut}")
        sets[name] = ([A for clips in per for A, _ in clips], [a for clips in per for _, a in clips])
    res: dict[str, Any] = {}
    for name, (XX, yy) in sets.items():
        pred = [clf.predict(A)[0] for A in XX]
        conf = confusion(yy, pred, acts)
        res[name] = {"accuracy": float(np.mean([a == b for a, b in zip(pred, yy)])), "confusion": conf,
                     "event_s_median": {a: float(np.median([len(A) / bank.fps for A, t in zip(XX, yy) if t == a]))
                                        for a in acts}}
    return res


def _fit(bank: Any, X: list[np.ndarray], y: list[str], g: list[str]) -> Any:
    from nsa.classify import ActionClassifier

    return ActionClassifier(fps=bank.fps, sr=bank.sr, features=bank.features, max_false_reject=0.0).fit(X, y, g)


def checks(args: argparse.Namespace) -> dict[str, Any]:
    from cross_synth import unseen_corpus

    from nsa.hmm.bank_classifier import bank_actions, training_clips
    from nsa.hmm.train import default_bank
    from nsa.research.classifier_cv import LabelledSet, cross_validate

    bank = default_bank()
    acts = bank_actions(bank)
    dev = _held(bank, acts, args.held_out, args.first, capture(args.stage, 0.0), args.jobs)
    dev_stage = _held(bank, acts, args.held_out, args.first, capture(args.stage, 1.0), args.jobs)
    corpus = unseen_corpus(bank, acts, args.jobs)
    res: dict[str, Any] = {}
    variant = f"{args.stage} at odds {args.odds:g}"
    for name, p in (("shipped", 0.0), (variant, args.odds)):
        X, y, g = training_clips(bank, n_jobs=args.jobs, capture=capture(args.stage, p))
        clf = _fit(bank, X, y, g)
        row: dict[str, Any] = {}
        for key, (Xt, yt, _) in (("S1 dev", dev), ("S2 corpus P09-P16", corpus), (f"dev with {args.stage} (record)", dev_stage)):
            pred = [clf.predict(A)[0] for A in Xt]
            row[key] = float(np.mean([a == b for a, b in zip(pred, yt)]))
            row[key + " recall"] = {a: float(np.mean([q == a for q, t in zip(pred, yt) if t == a])) for a in acts}
        cv = cross_validate(LabelledSet(X, np.array(y), np.array(y), np.array(g)), 5, 0, sr=bank.sr, fps=bank.fps)
        row["S3 synthetic CV"] = float(cv["accuracy"])
        row["S3 clips"], row["S3 groups"] = cv["n_clips"], cv["n_speakers"]
        res[name] = row
    base, var = res["shipped"], res[variant]
    res["rule"] = {k: bool(var[k] >= base[k] - 0.01) for k in ("S1 dev", "S2 corpus P09-P16", "S3 synthetic CV")}
    res["eligible"] = all(res["rule"].values())
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("diagnose", "checks", "trimmed"))
    ap.add_argument("--held-out", type=int, default=60)
    ap.add_argument("--first", type=int, default=200)
    ap.add_argument("--stage", choices=("agc", "ns", "opus", "all"), default=None, help="diagnose, checks: the stage")
    ap.add_argument("--odds", type=float, default=0.5, help="checks: the variant's odds of the stage")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args(argv)
    if args.what != "trimmed" and args.stage is None:
        ap.error(f"{args.what} needs --stage")
    from nsa.parallel import bound_thread_pools

    bound_thread_pools()
    run_and_report(lambda: {"diagnose": diagnose, "checks": checks, "trimmed": trimmed}[args.what](args), args,
                   {"what": args.what, "stage": args.stage})
    return 0


def run_and_report(run: Any, args: argparse.Namespace, extra: dict[str, Any]) -> dict[str, Any]:
    """``run()``'s JSON with ``extra``, the held-out speakers (``args.first``, ``args.held_out``), the
    wall time and the load, printed and, with ``args.out``, written there."""
    t0, load0 = time.perf_counter(), os.getloadavg()
    res = run()
    res.update({**extra, "held_out": f"speakers {args.first + 1}-{args.first + args.held_out}",
                "seconds": time.perf_counter() - t0, "load_average": {"start": load0, "end": os.getloadavg()}})
    text = json.dumps(res, indent=1)
    print(text)
    if args.out:
        from nsa.io.atomic import write_text

        write_text(Path(args.out), text + "\n")
    return res


if __name__ == "__main__":
    raise SystemExit(main())
