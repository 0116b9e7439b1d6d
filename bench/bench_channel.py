"""Channel invariance and front-end cost (issue 9).

For unseen takes of the default corpus's performers (take 9 of P01 and P02, every action, the
pristine voice), the same clip as a user would bring it: WAV at 48/16/8 kHz, OGG Vorbis, MP3
128 kbit/s, +20 dB SNR pink noise, a room of RT60 ~0.5 s (``nsa.corpus.channel.recordings``: the
noise and the room are not the corpus channel model's generators). Each copy goes through the
bank as replay does with no profile (features; action and model by
``nsa.live.choose.choose_model`` with the bank's default classifier; without ``--bank`` the default
bank's audio widened to the voice world, ``nsa.hmm.world_bank``; avhmm+ synthesis) and is
compared with the pristine copy: the same action? marker RMS (mm, against the take's motion
capture) within 10 % of the pristine RMS? The RMS is the head-frame face as ``nsa eval`` scores
it (T1-T3); ``posed_*`` is the output moved by the synthesised head against the capture moved by
its own head motion. Then the front end's cost per frame (batch and streaming, the shipped front
end against the paper's full-band MFCC, as a ratio in one run).

    python bench/bench_channel.py [--quick] [--bank BANK] [--json-name channel]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from _report import report


def invariance(bank, classifier, takes_dir: Path, performers: int = 2, take: int = 9) -> list[dict]:
    from nsa.corpus import make_corpus
    from nsa.corpus.channel import RECORDINGS, recordings
    from nsa.dataset import Dataset
    from nsa.hmm.synth import options_for
    from nsa.hmm.takes import prepare_takes
    from nsa.io.audio import load_audio
    from nsa.live.choose import choose_model
    from nsa.prep.headpose import apply_head_pose
    from nsa.research.evaluate import rms_mm

    corpus = make_corpus(takes_dir / "clean", performers=performers, takes=take, seed=0, channel="none")
    ds = Dataset.load(corpus)
    recs = [r for r in ds.takes if r.take == take]
    plus = options_for("avhmm+")
    rows = []
    for rec in recs:
        tk = ds.load_take(rec)
        prepared, = prepare_takes([tk], bank.preprocessor, bank.features)
        files = recordings(tk.audio, tk.sr, takes_dir / rec.take_id, seed=rec.take)
        ref = None
        for name in RECORDINGS:
            x = load_audio(files[name], bank.sr).samples
            A = bank.audio_features(x)
            n = min(len(A), len(prepared.X))
            A = A[:n]
            choice = choose_model(bank, A, classifier)
            action, model = choice.action, choice.model or bank.select(A)[0]
            frames = bank.synthesizer(model, plus).synthesize_frames(A)
            # The face as nsa eval scores it (head frame, T1-T3), and the posed output (face
            # moved by the synthesised head) against the capture posed by its own head motion.
            rms = rms_mm(frames.markers, prepared.X[:n])
            posed = rms_mm(frames.posed(), apply_head_pose(prepared.X[:n], prepared.head[:n])) \
                if frames.head is not None and prepared.head is not None else float("nan")
            if ref is None:
                ref = {"action": action, "rms": rms, "posed": posed}
            rows.append({"take": rec.take_id, "copy": name, "action": action, "model": model,
                         "rms_mm": rms, "same_action": action == ref["action"],
                         "rms_ratio": rms / ref["rms"], "posed_rms_mm": posed,
                         "posed_rms_ratio": posed / ref["posed"], "true_action": rec.action})
    return rows


def front_end_cost(seconds: float = 10.0, repeats: int = 3) -> list[dict]:
    from nsa.features import MfccConfig, StreamingMfcc, mfcc

    rng = np.random.default_rng(0)
    x = rng.normal(0, 0.05, int(48000 * seconds))
    paper = MfccConfig(nfilt=26, nfft=None, lowfreq=0.0, highfreq=None, energy="absolute", cmvn="none")
    shipped = MfccConfig.from_mapping(__import__("nsa.config", fromlist=["x"]).load_model_config()["features"])
    rows = []
    variants = (("paper full-band MFCC", paper),
                ("front end 2, level floor off", MfccConfig.resolve(shipped, level_floor_db=0.0)),
                ("front end 2, level floor 20 dB", MfccConfig.resolve(shipped, level_floor_db=20.0)),
                ("front end 2 + CMVN", MfccConfig.resolve(shipped, cmvn="event")))
    for label, cfg in variants:
        n = len(mfcc(x, 48000, config=cfg))
        t = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            mfcc(x, 48000, config=cfg)
            t.append(time.perf_counter() - t0)
        s = StreamingMfcc(48000, 60, cfg)
        t0 = time.perf_counter()
        for i in range(0, len(x), 800):
            s.push(x[i:i + 800])
        stream = time.perf_counter() - t0
        rows.append({"front end": label, "shipped": cfg == shipped, "batch_us_per_frame": 1e6 * min(t) / n,
                     "stream_us_per_frame": 1e6 * stream / n})
    base = rows[0]
    for r in rows:
        r["batch_ratio"] = r["batch_us_per_frame"] / base["batch_us_per_frame"]
        r["stream_ratio"] = r["stream_us_per_frame"] / base["stream_us_per_frame"]
    return rows


def main(argv: Sequence[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bank", help="bank file (default: the default bank)")
    ap.add_argument("--world", action="store_true",
                    help="widen --bank's audio to the voice world as replay does for the default bank")
    ap.add_argument("--json-name", default="channel")
    ap.add_argument("--quick", action="store_true", help="one performer's takes, a 2 s front-end clip")
    args = ap.parse_args(argv)
    import os

    from threadpoolctl import threadpool_limits

    from nsa.hmm.bank import Bank
    from nsa.hmm.train import default_bank

    threadpool_limits(int(os.environ.get("NSA_THREADS", "1")))  # as the CLI runs
    # As nsa replay chooses with no profile (cli._bank_and_classifier): the bank's default
    # classifier; without --model the default bank's audio widened to the voice world.
    from nsa.hmm.bank_classifier import default_classifier
    from nsa.hmm.world_bank import world_adapted

    bank = Bank.load(args.bank) if args.bank else default_bank()
    classifier = default_classifier(bank)
    if not args.bank or args.world:
        bank = world_adapted(bank)
    with tempfile.TemporaryDirectory() as tmp:
        rows = invariance(bank, classifier, Path(tmp), performers=1 if args.quick else 2)
    summary = []
    for name in dict.fromkeys(r["copy"] for r in rows):
        sub = [r for r in rows if r["copy"] == name]
        summary.append({"copy": name, "takes": len(sub),
                        "same_action": float(np.mean([r["same_action"] for r in sub])),
                        "rms_within_10pct": float(np.mean([abs(r["rms_ratio"] - 1) <= 0.10 for r in sub])),
                        "mean_rms_ratio": float(np.mean([r["rms_ratio"] for r in sub])),
                        "worst_rms_ratio": float(max(abs(r["rms_ratio"] - 1) for r in sub) + 1),
                        "posed_within_10pct": float(np.mean([abs(r["posed_rms_ratio"] - 1) <= 0.10 for r in sub])),
                        "mean_posed_ratio": float(np.mean([r["posed_rms_ratio"] for r in sub])),
                        "correct_action": float(np.mean([r["action"] == r["true_action"] for r in sub]))})
    degraded = [r for r in rows if r["copy"] != "wav_48k"]
    totals = {"same_action": float(np.mean([r["same_action"] for r in degraded])),
              "rms_within_10pct": float(np.mean([abs(r["rms_ratio"] - 1) <= 0.10 for r in degraded])),
              "posed_within_10pct": float(np.mean([abs(r["posed_rms_ratio"] - 1) <= 0.10 for r in degraded])),
              "cases": len(degraded)}
    inv = report(f"{args.json_name}_invariance", summary, {"per_take": rows, "totals": totals,
                                                           "features": bank.features})
    print("degraded copies:", totals)
    cost = report(f"{args.json_name}_front_end_cost", front_end_cost(2.0 if args.quick else 10.0))
    return {"invariance": inv, "front_end_cost": cost}


if __name__ == "__main__":
    main()
