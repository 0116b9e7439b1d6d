"""Gate clips before/after trajectory planning (issue 10 item 7), on corpus takes and real clips.

For each clip: synthesise (the demo's 4x4 bank, avhmm+), retarget to servo targets, then play
(a) the targets as they are and (b) the targets planned within the caps (``nsa.motion.plan``)
through the real ``robot.safety.SafetyGate`` on a frame clock (mock backend). Reports the gate's
velocity/acceleration clips per minute of motion and the lag (frames) of the cross-correlation
of the jaw angle the gate sent with the unfiltered jaw target. Optionally (``--head``) the neck
servos get the synthesised head pose (``nsa.prep.headpose``) when the bank carries it.

    nice -n 10 .venv/bin/python bench/bench_motion_plan.py [--clips N] [--corpus-takes N]
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import report  # noqa: E402

from nsa.motion.plan import Caps, plan_offline  # noqa: E402


#: A target jaw that moves less than this over the clip has no peak whose timing could be kept.
JAW_MOVES_RAD = 0.01


def xcorr_lag(sent: np.ndarray, target: np.ndarray, max_lag: int = 15) -> int:
    """Frames by which ``sent`` trails ``target`` at their cross-correlation peak."""
    a, b = sent - sent.mean(), target - target.mean()
    if not (a.any() and b.any()):
        return 0
    n = len(a)
    lags = range(-max_lag, max_lag + 1)
    xc = [np.dot(a[max(0, k):n + min(0, k)], b[max(0, -k):n - max(0, k)]) for k in lags]
    return int(list(lags)[int(np.argmax(xc))])


def play(q: np.ndarray, rig) -> tuple[np.ndarray, dict[str, int]]:
    from nsa.live.timing import FrameClock
    from robot.safety import SafetyGate
    from robot.simulated import MockBackend

    clock = FrameClock(rig.frame_rate)
    gate = SafetyGate(MockBackend(rig, clock=clock), rig, clock=clock)
    sent = np.empty_like(q)
    with gate:
        for k, row in enumerate(q):
            out = gate.send(dict(zip(rig.servo_names, row)))
            sent[k] = [out[n] for n in rig.servo_names]
            clock.advance()
    return sent, gate.stats.by_kind()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", type=int, default=24, help="nonverbal clips (0: none)")
    ap.add_argument("--corpus-takes", type=int, default=16)
    ap.add_argument("--margin", type=float, default=None)
    args = ap.parse_args()
    from nsa.corpus import default_corpus
    from nsa.dataset import Dataset
    from nsa.hmm.train import default_bank
    from nsa.io.audio import load_audio
    from nsa.live.pipeline import bank_neutral_face
    from nsa.live.replay import synthesize_clip
    from nsa.paths import shared_data_dir
    from robot.config import load_rig
    from sim.rig import default_retarget

    rig = load_rig()
    bank = default_bank(performers=4, takes=4)
    ret = default_retarget(rig.path, source_neutral=bank_neutral_face(bank))
    caps = Caps.of([s.max_speed for s in rig.servos], [s.max_accel for s in rig.servos],
                   [s.min for s in rig.servos], [s.max for s in rig.servos])
    jaw = rig.servo_names.index("jaw")
    neutral = np.array([s.neutral for s in rig.servos])
    clips: list[tuple[str, str, np.ndarray]] = []
    # corpus takes of performers the demo bank has not seen (P05..)
    ds = Dataset.load(default_corpus())
    recs = [r for r in ds.takes if r.performer in ("P05", "P06")][:args.corpus_takes]
    for r in recs:
        clips.append(("corpus", r.take_id, ds.load_take(r).audio))
    nv = shared_data_dir() / "nonverbal"
    if args.clips and (nv / "manifest.csv").is_file():
        rows = list(csv.DictReader((nv / "manifest.csv").open()))
        by_label: dict[str, list[dict]] = {}
        for row in rows:
            by_label.setdefault(row["label"], []).append(row)
        per = max(1, args.clips // max(1, len(by_label)))
        for label, rs in sorted(by_label.items()):
            # named by label and index, not file: the recordings' licences allow testing, not
            # redistributing what names them
            for i, row in enumerate(rs[:per]):
                clips.append(("nonverbal", f"{label} {i + 1}", load_audio(nv / row["file"], sr=bank.sr).samples))
    out_rows = []
    kw = {} if args.margin is None else {"margin": args.margin}
    for source, name, audio in clips:
        markers, _ = synthesize_clip(bank, audio)
        q = ret.markers_to_servos(markers)
        t0 = time.perf_counter()
        planned = plan_offline(q, caps, 1.0 / rig.frame_rate, start=neutral, **kw)
        plan_s = time.perf_counter() - t0
        minutes = len(q) / rig.frame_rate / 60.0
        for variant, traj in (("raw", q), ("planned", planned)):
            sent, clips_by = play(traj, rig)
            out_rows.append({"source": source, "clip": name, "variant": variant, "frames": len(q),
                             "vel_clips_per_min": clips_by.get("velocity", 0) / minutes,
                             "acc_clips_per_min": clips_by.get("acceleration", 0) / minutes,
                             # no jaw motion in the target (no event detected): no peak to time
                             "jaw_lag_frames": xcorr_lag(sent[:, jaw], q[:, jaw])
                             if np.ptp(q[:, jaw]) >= JAW_MOVES_RAD else None,
                             "jaw_rms_rad": float(np.sqrt(np.mean((sent[:, jaw] - q[:, jaw]) ** 2))),
                             "max_abs_sent_minus_target_rad": float(np.abs(sent - q).max()),
                             "plan_ms": plan_s * 1e3 if variant == "planned" else 0.0})
    summary = []
    for source in ("corpus", "nonverbal"):
        for variant in ("raw", "planned"):
            rs = [r for r in out_rows if r["source"] == source and r["variant"] == variant]
            if not rs:
                continue
            mins = sum(r["frames"] for r in rs) / rig.frame_rate / 60.0
            summary.append({
                "source": source, "variant": variant, "clips": len(rs), "minutes": mins,
                "vel_clips_per_min": sum(r["vel_clips_per_min"] * r["frames"] for r in rs) / rig.frame_rate / 60 / mins,
                "acc_clips_per_min": sum(r["acc_clips_per_min"] * r["frames"] for r in rs) / rig.frame_rate / 60 / mins,
                "worst_clip_clips_per_min": max(r["vel_clips_per_min"] + r["acc_clips_per_min"] for r in rs),
                "jaw_lag_frames_max": max((abs(r["jaw_lag_frames"]) for r in rs
                                           if r["jaw_lag_frames"] is not None), default=0),
                "clips_with_jaw_motion": sum(r["jaw_lag_frames"] is not None for r in rs),
                "jaw_rms_rad_mean": float(np.mean([r["jaw_rms_rad"] for r in rs])),
                "max_abs_sent_minus_target_rad": max(r["max_abs_sent_minus_target_rad"] for r in rs),
                "plan_ms_mean": float(np.mean([r["plan_ms"] for r in rs]))})
    report("motion_plan", summary, {"clips": out_rows})


if __name__ == "__main__":
    main()
