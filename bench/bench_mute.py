"""The event detector after digital silence (issue 9 item 6 at every floor level): the plain
detector (V2: ``mute_s = 0``) against the mute-aware one (D: ``mute_s``, ``gate_hold_s``), in one run.

Parts (the pre-registered rule: docs/results/real_voices.md "Session 27: L", /tmp notes of L):

* ``design``: the set ``gate_hold_s`` was chosen on (never a rule's set): takes 17-20 of P01-P08
  through the default corpus's channel model, and noise seeds 100-102;
* ``floors`` (a): >= 0.5 s of digital zeros then 6 s of stationary noise, and noise 2 s -> zeros
  0.5 s -> noise 6 s; white, pink, babble (12 talkers), hum; -90..-30 dBFS RMS; int16; 48 kHz and
  16 kHz (resampled to the bank's 48 kHz as replay reads it); seeds 0-2; events batch and streaming;
* ``corpus`` (b): the 256 takes of the default corpus: events, first onset, decision frame;
* ``heldout`` (c): takes 13-16 of P01-P08, replay's ``synthesize_clip`` as ``nsa replay`` runs it;
* ``dropouts`` (d): 8 s of noise with 20 ms digital dropouts every 150-400 ms, -60..-30 dBFS
  (and, reported only, the same after a 0.5 s mute);
* ``latency`` (e): bench_latency's stream through the live front end and detector, V2 and D
  alternating: onset decisions and time per frame.

Features are the shipped front end's (``features_config()``); the detector's settings are
``[detect]`` of config/live.toml, plus ``mute_s``/``gate_hold_s`` for D.

    python bench/bench_mute.py --only design floors corpus heldout dropouts latency [--json FILE]
    python bench/bench_mute.py --only floors dropouts --plain --floors relative-gated  # a front end pinned
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Iterable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

SR, FPS = 48000, 60
KINDS = ("white", "pink", "babble", "hum")
LEVELS = tuple(range(-90, -29, 10))
DROPOUT_LEVELS = tuple(range(-60, -29, 10))
DESIGN_HOLDS = (0.5, 0.8)
DESIGN_SETTLES = (0.2, 0.3, 0.5)


def detect_settings() -> dict[str, float]:
    from nsa.live.config import LiveConfig

    # (the mutes on the plain detector, whatever [detect] level_s says: this bench feeds column 0 only)
    return {k: v for k, v in LiveConfig.load().detect.items() if k not in ("mute_s", "gate_hold_s", "level_s")}


def variants(hold: float | None = None) -> dict[str, dict[str, float]]:
    """V2 and D's extra detector settings (D: the shipped constants unless ``hold`` is given)."""
    from nsa.live.events import GATE_HOLD_S, MUTE_S, MUTE_SETTLE_S

    return {"V2": {"mute_s": 0.0},
            "D": {"mute_s": MUTE_S, "gate_hold_s": GATE_HOLD_S if hold is None else hold, "mute_settle_s": MUTE_SETTLE_S}}


def run_detector(e: np.ndarray, silent: np.ndarray, **settings: float) -> list[dict[str, int]]:
    """Every event kept by ``detect_events`` (same rules), with the frame its onset was decided on."""
    from nsa.live.events import EventDetector, detect_events

    det = EventDetector(fps=FPS, **{**detect_settings(), **settings})
    decided = []
    for k, (x, z) in enumerate(zip(e, silent)):
        if det.push(x, bool(z)) == "onset":
            decided.append((det.onset_frame, k))
    when = dict(decided)
    events = detect_events(e, EventDetector(fps=FPS, **{**detect_settings(), **settings}), silent)
    return [{"onset": ev.onset, "offset": ev.offset, "decided": when[ev.onset]} for ev in events]


# ``--floors``: the front end's ``floors`` pinned for this run (None: config/model.toml's default),
# so a comparison of front ends never depends on which one is the default at the time.
FLOORS_PIN: str | None = None


def front_end() -> Any:
    from nsa.features import MfccConfig
    from nsa.hmm.takes import features_config

    cfg = features_config()
    return cfg if FLOORS_PIN is None else MfccConfig.resolve(cfg, floors=FLOORS_PIN)


def features(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from nsa.features import digital_silence, mfcc

    cfg = front_end()
    A = mfcc(x, SR, FPS, config=cfg, raw=True)
    return A[:, 0], digital_silence(x, SR, FPS, len(A), cfg)


def streamed(x: np.ndarray, block: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """The live front end's energy column and marks, pushed in PortAudio-sized blocks."""
    from nsa.features import StreamingMfcc

    m = StreamingMfcc(SR, FPS, front_end(), normalise=False)
    cols, marks = [], []
    for i in range(0, len(x), block):
        cols.append(m.push(x[i:i + block])[:, 0])
        marks.append(m.silent.copy())
    cols.append(m.flush()[:, 0])
    marks.append(m.silent.copy())
    return np.concatenate(cols), np.concatenate(marks)


def longest_zero_run_s(x: np.ndarray) -> float:
    z = np.concatenate([[0], (np.asarray(x) == 0).astype(np.int8), [0]])
    d = np.diff(z)
    runs = np.flatnonzero(d == -1) - np.flatnonzero(d == 1)
    return float(runs.max() / SR) if runs.size else 0.0


# --- synthetic floors ------------------------------------------------------------------------
def _noise(kind: str, seconds: float, level: float, rng: np.random.Generator, sr: int) -> np.ndarray:
    from floor_cue_study import at_level, noise

    from nsa.io.audio import resample

    v = noise(kind, int(seconds * SR), rng)
    if sr != SR:
        v = resample(v, SR, sr)
    return at_level(v, level)


def floor_clip(case: str, kind: str, level: float, seed: int, sr: int) -> np.ndarray:
    """One clip of part (a) or (d), at ``sr`` then (16 kHz) resampled to the bank's 48 kHz."""
    from nsa.io.audio import resample

    rng = np.random.default_rng([seed, int(-level), KINDS.index(kind), sr, 0x6A7E])
    z = np.zeros(int(0.5 * sr))
    if case == "zeros-noise":
        x = np.concatenate([z, _noise(kind, 6.0, level, rng, sr)])
    elif case == "noise-zeros-noise":
        x = np.concatenate([_noise(kind, 2.0, level, rng, sr), z, _noise(kind, 6.0, level, rng, sr)])
    elif case in ("dropouts", "mute-dropouts"):
        x = _noise(kind, 8.0, level, rng, sr)
        t = int(rng.uniform(0.15, 0.4) * sr)
        while t < len(x):
            x[t:t + int(0.02 * sr)] = 0.0
            t += int(rng.uniform(0.15, 0.4) * sr)
        if case == "mute-dropouts":
            x = np.concatenate([z, x])
    else:
        raise ValueError(case)
    return x if sr == SR else np.asarray(resample(x, sr, SR), dtype=np.float64)


def floor_rows(cases: Iterable[str], levels: Iterable[int], seeds: Iterable[int], rates: Iterable[int],
               vs: dict[str, dict[str, float]]) -> list[dict[str, Any]]:
    rows = []
    for case in cases:
        for kind in KINDS:
            for level in levels:
                for seed in seeds:
                    for sr in rates:
                        x = floor_clip(case, kind, level, seed, sr)
                        e, s = features(x)
                        es, ss = streamed(x)
                        row: dict[str, Any] = {"case": case, "kind": kind, "level_dbfs": level, "seed": seed,
                                               "sr": sr, "stream_equals_batch": bool(np.allclose(e, es, rtol=0, atol=1e-9)
                                                                                     and np.array_equal(s, ss))}
                        for name, extra in vs.items():
                            row[f"events_{name}"] = len(run_detector(e, s, **extra))
                            row[f"events_{name}_stream"] = len(run_detector(es, ss, **extra))
                        rows.append(row)
    return rows


# --- corpus takes ----------------------------------------------------------------------------
def take_row(name: str, x: np.ndarray, vs: dict[str, dict[str, float]]) -> dict[str, Any]:
    e, s = features(x)
    row: dict[str, Any] = {"take": name, "zero_fraction": float(np.mean(x == 0)),
                           "longest_zero_run_s": longest_zero_run_s(x)}
    for v, extra in vs.items():
        evs = run_detector(e, s, **extra)
        row[f"events_{v}"] = [(ev["onset"], ev["offset"]) for ev in evs]
        row[f"start_{v}"] = evs[0]["onset"] / FPS if evs else None
        row[f"decided_{v}"] = evs[0]["decided"] / FPS if evs else None
    return row


def corpus_rows(vs: dict[str, dict[str, float]]) -> list[dict[str, Any]]:
    from nsa.corpus import default_corpus
    from nsa.io.audio import load_audio

    root = Path(default_corpus())
    files = sorted((root / "audio").glob("*.wav"))
    return [take_row(f.stem, load_audio(f, sr=SR, warn_clipping=False).samples.astype(np.float64), vs)
            for f in files]


def generated_rows(takes: Iterable[int], vs: dict[str, dict[str, float]]) -> list[dict[str, Any]]:
    from nsa.corpus.make import TakeSpec, generate_take
    from nsa.markers import ACTIONS

    rows = []
    for p in range(8):
        for action in ACTIONS:
            for take in takes:
                spec = TakeSpec(p, action, take, 0, 60, SR, 0.3, 1.5, "world")
                rows.append(take_row(spec.take_id, generate_take(spec)[0].astype(np.float64), vs))
    return rows


def take_summary(rows: list[dict[str, Any]], a: str = "V2", b: str = "D") -> dict[str, Any]:
    lost = [r["take"] for r in rows if r[f"events_{a}"] and not r[f"events_{b}"]]
    gained = [r["take"] for r in rows if r[f"events_{b}"] and not r[f"events_{a}"]]
    plain = [r for r in rows if r["longest_zero_run_s"] < 0.010]
    changed_plain = [r["take"] for r in plain if r[f"events_{a}"] != r[f"events_{b}"]]
    both = [r for r in rows if r[f"start_{a}"] is not None and r[f"start_{b}"] is not None]
    start = np.array([r[f"start_{b}"] - r[f"start_{a}"] for r in both])
    decided = np.array([r[f"decided_{b}"] - r[f"decided_{a}"] for r in both])
    gated = [r for r in both if r["longest_zero_run_s"] >= 0.010]
    gs = np.array([r[f"start_{b}"] - r[f"start_{a}"] for r in gated])
    gd = np.array([r[f"decided_{b}"] - r[f"decided_{a}"] for r in gated])

    def dist(v: np.ndarray) -> dict[str, float] | None:
        if not v.size:
            return None
        return {"min": float(v.min()), "median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
                "max": float(v.max()), "n_nonzero": int(np.sum(np.abs(v) > 1e-9))}

    return {"takes": len(rows), "with_zero_run_10ms": len(rows) - len(plain),
            "with_event": {a: sum(bool(r[f"events_{a}"]) for r in rows), b: sum(bool(r[f"events_{b}"]) for r in rows)},
            "lost": lost, "gained": gained, "plain_takes": len(plain), "plain_changed": changed_plain,
            "start_delay_s": dist(start), "decision_delay_s": dist(decided),
            "gated_start_delay_s": dist(gs), "gated_decision_delay_s": dist(gd),
            "over_0_3s_start": [r["take"] for r in both if r[f"start_{b}"] - r[f"start_{a}"] > 0.3 + 1e-9]}


# --- replay (c) ------------------------------------------------------------------------------
def heldout_rows(takes: Iterable[int], vs: dict[str, dict[str, float]]) -> list[dict[str, Any]]:
    from threadpoolctl import threadpool_limits

    from nsa.app.synthesize import bank_and_classifier
    from nsa.corpus.make import TakeSpec, generate_take
    from nsa.hmm.train import default_bank
    from nsa.live.replay import synthesize_clip
    from nsa.markers import ACTIONS

    bank, clf = bank_and_classifier(default_bank(), default="default")
    rows = []
    for p in range(8):
        for action in ACTIONS:
            for take in takes:
                spec = TakeSpec(p, action, take, 0, 60, SR, 0.3, 1.5, "world")
                audio = generate_take(spec)[0]
                row: dict[str, Any] = {"take": spec.take_id, "true_action": action,
                                       "longest_zero_run_s": longest_zero_run_s(audio)}
                for v, extra in vs.items():
                    with threadpool_limits(limits=1, user_api="blas"):
                        _, info = synthesize_clip(bank, audio, clf, detect={**detect_settings(), **extra})
                    row[f"action_{v}"] = info["action"]
                    row[f"events_{v}"] = len(info["events"])
                    row[f"starts_{v}"] = [ev["start_s"] for ev in info["events"]]
                rows.append(row)
    return rows


# --- live cost (e) ---------------------------------------------------------------------------
def latency_rows(seconds: float, rounds: int) -> dict[str, Any]:
    """bench_latency's stream (unseen voices, babble, a noise floor: no digital silence), fed to the
    live front end and detector one hop at a time as unpaced ``nsa live`` does, V2 and D alternating
    in one process: the onset decisions and the time per frame (features + detector). V2's front end
    has no digital-silence mark: the mark is stubbed out for it."""
    import nsa.features as features
    from bench_latency import make_stream

    from nsa.features import StreamingMfcc
    from nsa.hmm.takes import features_config
    from nsa.live.events import EventDetector

    sig, _ = make_stream(seconds, SR, FPS)
    hop = SR // FPS
    real_mark = features._holds_digital_silence
    out: dict[str, Any] = {"seconds": seconds, "rounds": rounds, "frame_us": {"V2": [], "D": []}, "onsets": {}}
    for _ in range(rounds):
        for name, extra in variants().items():
            if name == "V2":
                features._holds_digital_silence = lambda frames, run: np.zeros(len(frames), bool)  # type: ignore
            try:
                m = StreamingMfcc(SR, FPS, features_config(), normalise=False)
                det = EventDetector(fps=FPS, **{**detect_settings(), **extra})
                onsets, marks, times = [], 0, []
                for i in range(0, len(sig), hop):
                    t0 = time.perf_counter()
                    frames = m.push(sig[i:i + hop])
                    for a, z in zip(frames, m.silent):
                        if det.push(a[0], bool(z)) == "onset":
                            onsets.append(det.t - 1)
                    times.append(time.perf_counter() - t0)
                    marks += int(m.silent.sum())
            finally:
                features._holds_digital_silence = real_mark
            out["frame_us"][name].append(float(np.mean(times) * 1e6))
            out["onsets"][name] = onsets
            out.setdefault("silent_frames", {})[name] = marks
    v2, d = np.array(out["frame_us"]["V2"]), np.array(out["frame_us"]["D"])
    out["summary"] = {"same_onset_decisions": out["onsets"]["V2"] == out["onsets"]["D"],
                      "onsets": len(out["onsets"]["D"]), "V2_us_per_frame": float(np.median(v2)),
                      "D_us_per_frame": float(np.median(d)), "ratio_D_over_V2": float(np.median(d / v2)),
                      "D_minus_V2_ms_per_frame": float(np.median(d - v2) / 1e3)}
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", default=["floors", "corpus", "heldout", "dropouts"],
                    choices=["design", "floors", "corpus", "heldout", "dropouts", "latency"])
    ap.add_argument("--json", default=None, help="write every row here")
    ap.add_argument("--floors", default=None, choices=["absolute", "relative", "relative-gated"],
                    help="pin the front end's floors (default: config/model.toml's)")
    ap.add_argument("--plain", action="store_true", help="only the plain detector (V2: mute_s = 0)")
    args = ap.parse_args(argv)
    global FLOORS_PIN
    FLOORS_PIN = args.floors
    out: dict[str, Any] = {"detect": detect_settings(), "variants": variants(), "front_end_floors": front_end().floors}
    print("front end floors:", out["front_end_floors"])
    t0 = time.time()
    if "design" in args.only:
        vs = {"V2": {"mute_s": 0.0}}
        vs.update({f"D{h:g}_{st:g}": {**variants()["D"], "gate_hold_s": h, "mute_settle_s": st}
                   for h in DESIGN_HOLDS for st in DESIGN_SETTLES})
        takes = generated_rows((17, 18, 19, 20), vs)
        out["design_takes"] = takes
        out["design_summary"] = {v: take_summary(takes, "V2", v) for v in vs if v != "V2"}
        out["design_floors"] = floor_rows(("zeros-noise", "noise-zeros-noise", "mute-dropouts"), LEVELS,
                                          (100, 101, 102), (SR,), vs)
        for v, s in out["design_summary"].items():
            fl = sum(r[f"events_{v}"] for r in out["design_floors"] if r["case"] != "mute-dropouts")
            print(f"{v}: lost {len(s['lost'])} {s['lost']} start>0.3 {s['over_0_3s_start']} "
                  f"start {s['gated_start_delay_s']} decided {s['gated_decision_delay_s']} floor events {fl}")
        print("V2 floor events", sum(r["events_V2"] for r in out["design_floors"]))
    vs = {"V2": variants()["V2"]} if args.plain else variants()
    if "floors" in args.only:
        rows = floor_rows(("zeros-noise", "noise-zeros-noise"), LEVELS, (0, 1, 2), (SR, 16000), vs)
        out["floors"] = rows
        for col in (f"events_{v}{m}" for v in vs for m in ("", "_stream")):
            print(col, sum(r[col] for r in rows), "clips with any:", sum(r[col] > 0 for r in rows), "of", len(rows))
        print("stream == batch (energy and marks):", sum(r["stream_equals_batch"] for r in rows), "of", len(rows))
    if "dropouts" in args.only:
        rows = floor_rows(("dropouts", "mute-dropouts"), DROPOUT_LEVELS, (0, 1, 2), (SR,), vs)
        out["dropouts"] = rows
        for case in ("dropouts", "mute-dropouts"):
            rs = [r for r in rows if r["case"] == case]
            print(case, {c: sum(r[c] for r in rs) for c in (f"events_{v}{m}" for v in vs for m in ("", "_stream"))},
                  "of", len(rs), "clips")
    if "corpus" in args.only:
        rows = corpus_rows(vs)
        out["corpus"] = rows
        out["corpus_summary"] = take_summary(rows)
        print(json.dumps(out["corpus_summary"], indent=1))
    if "heldout" in args.only:
        rows = heldout_rows((13, 14, 15, 16), vs)
        out["heldout"] = rows
        same = sum(r["action_V2"] == r["action_D"] for r in rows)
        lost = [r["take"] for r in rows if r["events_V2"] and not r["events_D"]]
        out["heldout_summary"] = {"same_action": same, "clips": len(rows), "lost_event": lost,
                                  "correct_V2": sum(r["action_V2"] == r["true_action"] for r in rows),
                                  "correct_D": sum(r["action_D"] == r["true_action"] for r in rows),
                                  "differ": [r["take"] for r in rows if r["action_V2"] != r["action_D"]]}
        print(json.dumps(out["heldout_summary"], indent=1))
    if "latency" in args.only:
        import os

        out["latency"] = latency_rows(60.0, 5)
        out["latency"]["loadavg"] = os.getloadavg()
        print(json.dumps(out["latency"]["summary"]), "load", out["latency"]["loadavg"])
    out["seconds"] = time.time() - t0
    print(f"{out['seconds']:.0f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
