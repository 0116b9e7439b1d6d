"""A room's noise and the event detector (issue 9: "a noise-only clip animates nothing"): the plain
detector (P: the features' column 0, frame by frame) against the confirmed detector (N2: ``[detect]
level_s``: P's events, announced only once the band level, a power mean over 0.1 s, confirms them)
and N4 (N2 whose level reader's floor has ``floor_dip_s`` of its history at or under it: "Session 31:
L"), in one run.

Parts (the lead's pre-registered rules: docs/results/real_voices.md "Session 28: L" (N, session 28's
level reader as the detector) and "Session 29: L" (N2)):

* ``design``: the sets the detectors were looked at on while written (never a rule's set): noise
  seeds 100-102 and takes 17-24 of P01-P08 through the default channel model;
* ``noise`` (a): 10 s of white, pink, brown, 12- and 8-talker babble, 50 Hz and 60 Hz hum (four
  harmonics, random phases), -70..-30 dBFS RMS in steps of 10, int16, made at 48 kHz and 16 kHz
  (resampled to the bank's 48 kHz, as replay reads it), seeds 23-25: events, batch and streaming;
* ``replay`` (a): ``nsa replay CLIP --backend mock --fast --json`` on the -50 and -30 dBFS clips of
  each kind at 48 kHz (written as int16 WAV), both variants: animated events;
* ``corpus`` (b): the 256 takes of the default corpus: events and first onset, and the voice's
  true start (``truth``: the generator's script, and the clean take's own level);
* ``room`` (c): takes 25-28 of P01-P08, every action, default channel model, alone and mixed with
  50 Hz hum and with 12-talker babble at 15 dB SNR (the take's RMS over the noise's; noise seeds
  23-25): replay's action and events (``synthesize_clip`` as ``nsa replay`` runs it);
* ``latency`` (e): bench_latency's stream (no digital silence) through the live front end(s) and
  detector one hop at a time, P and N2 alternating in one process: each placed sound's decision
  latency (the end of the frame its onset was decided on, minus the sound's start) and the time
  per frame.

    python bench/bench_noise_events.py --only noise replay corpus room latency [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Iterable

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

SR, FPS = 48000, 60
KINDS = ("white", "pink", "brown", "babble12", "babble8", "hum50", "hum60")
# voiced multi-talker babble (nsa.corpus.backgrounds.voiced_babble: 6 talkers of speech-like syllables, many
# pitches at once), session 32's new kind: appended, so every earlier kind's index, and so its samples, stay
VOICED_KINDS = ("vbabble6",)
ALL_KINDS = KINDS + VOICED_KINDS
LEVELS = tuple(range(-70, -29, 10))
RATES = (48000, 16000)


def variants() -> dict[str, dict[str, float]]:
    from nsa.live.events import FLOOR_DIP_S, LEVEL_S

    # (session 30's N3, a held lower margin, was measured against its rule and removed: real_voices.md "Session 30: L")
    # N4: N2 whose level reader's floor has FLOOR_DIP_S of its history at or under it ("Session 31: L")
    return {"P": {"level_s": 0.0, "floor_dip_s": 0.0}, "N2": {"level_s": LEVEL_S, "floor_dip_s": 0.0},
            "N4": {"level_s": LEVEL_S, "floor_dip_s": FLOOR_DIP_S}}


# the keys a variant sets: the shipped config's own values of them are not read
VARIANT_KEYS = ("level_s", "floor_dip_s")


def detect_settings(extra: dict[str, float]) -> dict[str, float]:
    from nsa.live.config import LiveConfig

    return {**{k: v for k, v in LiveConfig.load().detect.items() if k not in VARIANT_KEYS}, **extra}


# --- noise -----------------------------------------------------------------------------------
def noise(kind: str, n: int, rng: np.random.Generator, sr: int) -> np.ndarray:
    """One of the rule's backgrounds, unit RMS before ``at_level``."""
    from nsa.corpus.channel import babble

    if kind == "white":
        return rng.standard_normal(n)
    if kind in ("pink", "brown"):   # 1/f and 1/f^2 power (a fan's rumble is brown-like)
        X = np.fft.rfft(rng.standard_normal(n))
        f = np.fft.rfftfreq(n, 1.0 / sr)
        X[1:] /= np.sqrt(f[1:]) if kind == "pink" else f[1:]
        X[0] = 0.0
        return np.fft.irfft(X, n)
    if kind.startswith("babble"):
        return babble(n, sr, rng, talkers=int(kind[6:]))
    if kind.startswith("vbabble"):
        from nsa.corpus.backgrounds import voiced_babble

        return voiced_babble(n, sr, rng, talkers=int(kind[7:]))
    if kind.startswith("hum"):      # mains and three harmonics (1/k), random phases, a little hiss
        f0 = float(kind[3:])
        t = np.arange(n) / sr
        ph = rng.uniform(0, 2 * np.pi, 4)
        h = sum(np.sin(2 * np.pi * f0 * (k + 1) * t + ph[k]) / (k + 1) for k in range(4))
        return h / np.std(h) + 10 ** (-30 / 20) * rng.standard_normal(n)
    raise ValueError(f"unknown noise kind {kind!r}")


def at_level(v: np.ndarray, dbfs: float) -> np.ndarray:
    """RMS at ``dbfs`` re full scale 1.0, quantised to int16 as a WAV holds it."""
    v = v / np.sqrt(np.mean(v ** 2)) * 10 ** (dbfs / 20)
    return np.clip(np.round(v * 32767.0), -32768, 32767) / 32767.0


def noise_clip(kind: str, level: float, seed: int, sr: int, seconds: float = 10.0) -> np.ndarray:
    """A noise-only clip made at ``sr``, int16, then at the bank's 48 kHz (as replay reads it)."""
    from nsa.io.audio import resample

    rng = np.random.default_rng([seed, int(-level), ALL_KINDS.index(kind), sr, 0x5E28])
    x = at_level(noise(kind, int(seconds * sr), rng, sr), level)
    return x if sr == SR else np.asarray(resample(x, sr, SR), dtype=np.float64)


QUIET_START_S = (0.05, 0.2)
QUIET_DBFS = -70.0


def quiet_start_clip(kind: str, level: float, seed: int, sr: int = SR, seconds: float = 10.0) -> np.ndarray:
    """``noise_clip``'s clip whose first 0.05-0.2 s (drawn per clip) are the same noise at -70 dBFS:
    a near-silent start, then the babble (the room before it fills; real_voices.md "Session 31: L")."""
    from nsa.io.audio import resample

    rng = np.random.default_rng([seed, int(-level), ALL_KINDS.index(kind), sr, 0x9A1E])
    v = noise(kind, int(seconds * sr), rng, sr)
    v = v / np.sqrt(np.mean(v ** 2)) * 10 ** (level / 20)
    q = int(rng.uniform(*QUIET_START_S) * sr)
    v[:q] *= 10 ** ((QUIET_DBFS - level) / 20)
    x = np.clip(np.round(v * 32767.0), -32768, 32767) / 32767.0
    return x if sr == SR else np.asarray(resample(x, sr, SR), dtype=np.float64)


# --- the detector's input, batch and streaming ------------------------------------------------
Inputs = tuple[np.ndarray, "np.ndarray | None"]   # (column 0, the band level or None), per frame


def detector_input(x: np.ndarray, extra: dict[str, float]) -> Inputs:
    """What replay feeds its detector: column 0, and the band level when ``level_s`` confirms."""
    from nsa.features import mfcc
    from nsa.hmm.takes import features_config
    from nsa.live.events import EventDetector, band_level

    cfg = features_config()
    A = mfcc(x, SR, FPS, config=cfg, raw=True)
    det = EventDetector(fps=FPS, **detect_settings(extra))
    return A[:, 0], (band_level(x, SR, FPS, len(A), cfg) if det.reads_level else None)


def streamed_input(x: np.ndarray, extra: dict[str, float], block: int = 256) -> Inputs:
    """What the live pipeline feeds its detector, pushed in PortAudio-sized blocks."""
    from nsa.features import StreamingMfcc
    from nsa.hmm.takes import features_config
    from nsa.live.events import EventDetector, StreamingLevel

    cfg = features_config()
    det = EventDetector(fps=FPS, **detect_settings(extra))
    m: Any = StreamingLevel(SR, FPS, cfg) if det.reads_level else None
    f = StreamingMfcc(SR, FPS, cfg, normalise=False)
    cols, levels = [], []
    for i in range(0, len(x), block):
        cols.append(f.push(x[i:i + block])[:, 0])
        if m is not None:
            levels.append(m.push(x[i:i + block]))
    cols.append(f.flush()[:, 0])
    if m is not None:
        levels.append(m.flush())
    return np.concatenate(cols), (np.concatenate(levels) if m is not None else None)


def events_of(inputs: Inputs, extra: dict[str, float]) -> list[dict[str, int]]:
    """Every event ``detect_events`` keeps, with the frame its onset was decided on (pushed live)."""
    from nsa.live.events import EventDetector, detect_events

    e, level = inputs
    det = EventDetector(fps=FPS, **detect_settings(extra))
    decided = {}
    for k, v in enumerate(e):
        if det.push(v, False, None if level is None else float(level[k])) == "onset":
            decided.setdefault(det.onset_frame, k)
    evs = detect_events(e, EventDetector(fps=FPS, **detect_settings(extra)), level=level)
    return [{"onset": ev.onset, "offset": ev.offset, "decided": decided.get(ev.onset, -1)} for ev in evs]


def noise_rows(seeds: Iterable[int], rates: Iterable[int], levels: Iterable[int] = LEVELS) -> list[dict[str, Any]]:
    vs = variants()
    rows = []
    for kind in KINDS:
        for level in levels:
            for seed in seeds:
                for sr in rates:
                    x = noise_clip(kind, level, seed, sr)
                    row: dict[str, Any] = {"kind": kind, "level_dbfs": level, "seed": seed, "sr": sr}
                    for name, extra in vs.items():
                        batch = events_of(detector_input(x, extra), extra)
                        stream = events_of(streamed_input(x, extra), extra)
                        row[f"events_{name}"] = len(batch)
                        row[f"events_{name}_stream"] = len(stream)
                        row[f"spans_{name}"] = [(ev["onset"], ev["offset"]) for ev in batch]
                        row[f"stream_same_{name}"] = [(ev["onset"], ev["offset"]) for ev in stream] == row[f"spans_{name}"]
                    rows.append(row)
    return rows


def noise_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"clips": len(rows)}
    for v in variants():
        out[v] = {"events": sum(r[f"events_{v}"] for r in rows),
                  "events_stream": sum(r[f"events_{v}_stream"] for r in rows),
                  "clips_with_event": sum(r[f"events_{v}"] > 0 for r in rows),
                  "stream_same": sum(r[f"stream_same_{v}"] for r in rows),
                  "by_kind": {k: sum(r[f"events_{v}"] for r in rows if r["kind"] == k) for k in KINDS},
                  "by_level": {str(lv): sum(r[f"events_{v}"] for r in rows if r["level_dbfs"] == lv) for lv in LEVELS},
                  "by_rate": {str(sr): sum(r[f"events_{v}"] for r in rows if r["sr"] == sr) for sr in RATES}}
    return out


# --- nsa replay --json on noise (a) ------------------------------------------------------------
def replay_rows(seeds: Iterable[int], levels: Iterable[int] = (-50, -30)) -> list[dict[str, Any]]:
    """``nsa replay CLIP --backend mock --fast --json --config LIVE`` (nsa.cli.main, in process),
    LIVE = config/live.toml with the variant's ``[detect]`` keys set."""
    import contextlib
    import io

    import soundfile as sf

    from nsa.cli import main as cli_main
    from nsa.live.config import LIVE_CONFIG

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        configs = {}
        for name, extra in variants().items():
            # (the shipped file's own lines for these keys out first: a key twice is a TOML error)
            text = re.sub(r"(?m)^(%s) = .*\n" % "|".join(extra), "", LIVE_CONFIG.read_text())
            keys = "".join(f"{k} = {v!r}\n" for k, v in extra.items())
            configs[name] = Path(tmp) / f"live_{name}.toml"
            configs[name].write_text(text.replace("[detect]\n", "[detect]\n" + keys, 1))
        for kind in KINDS:
            for level in levels:
                for seed in seeds:
                    wav = Path(tmp) / f"{kind}_{-level}_{seed}.wav"
                    sf.write(wav, noise_clip(kind, level, seed, SR), SR, subtype="PCM_16")
                    row: dict[str, Any] = {"kind": kind, "level_dbfs": level, "seed": seed}
                    for name in variants():
                        out = io.StringIO()
                        with contextlib.redirect_stdout(out):
                            cli_main(["replay", str(wav), "--backend", "mock", "--fast", "--json",
                                      "--config", str(configs[name]), "--out", str(Path(tmp) / f"out_{name}")])
                        doc = json.loads(out.getvalue())
                        evs = doc.get("events", [])
                        row[f"events_{name}"] = len(evs)
                        row[f"animated_{name}"] = sum(bool(ev.get("animated")) for ev in evs)
                        row[f"actions_{name}"] = [ev.get("action") for ev in evs]
                    rows.append(row)
                    print("[replay]", json.dumps(row), flush=True)
    return rows


# --- corpus takes (b) ------------------------------------------------------------------------
def truth(spec: Any) -> dict[str, float]:
    """Where the take's voice really starts: ``script_s``, the first phase of the generator's script
    (a laugh's burst, a sob, a sneeze's 'ah', a yawn's opening), and ``level_s``, the first frame the
    CLEAN take (the same voice, no channel) reads within 30 dB of its own peak band level."""
    from dataclasses import replace

    from nsa.corpus.make import generate_take
    from nsa.features import mfcc
    from nsa.hmm.takes import features_config
    from nsa.live.events import _level_config

    clean, _, info = generate_take(replace(spec, channel="none"))
    lev = mfcc(clean.astype(np.float64), SR, FPS, config=_level_config(features_config()), raw=True)[:, 0]
    return {"script_s": float(min(s for _, s, _ in info["events"])),
            "level_s": float(np.argmax(lev >= lev.max() - 30 / (10 / np.log(10))) / FPS)}


def take_row(name: str, x: np.ndarray, spec: Any = None) -> dict[str, Any]:
    row: dict[str, Any] = {"take": name}
    for v, extra in variants().items():
        evs = events_of(detector_input(x, extra), extra)
        row[f"events_{v}"] = [(ev["onset"], ev["offset"]) for ev in evs]
        row[f"start_{v}"] = evs[0]["onset"] / FPS if evs else None
        row[f"decided_{v}"] = evs[0]["decided"] / FPS if evs else None
    if spec is not None:
        row["truth"] = truth(spec)
    return row


def _spec(take_id: str, take: int | None = None) -> Any:
    from nsa.corpus.make import TakeSpec

    perf, action, k = take_id.split("_")
    return TakeSpec(int(perf[1:]) - 1, action, int(k) if take is None else take, 0, 60, SR, 0.3, 1.5, "world")


def corpus_rows() -> list[dict[str, Any]]:
    from nsa.corpus import default_corpus
    from nsa.io.audio import load_audio

    files = sorted((Path(default_corpus()) / "audio").glob("*.wav"))
    return [take_row(f.stem, load_audio(f, sr=SR, warn_clipping=False).samples.astype(np.float64), _spec(f.stem))
            for f in files]


def generated_rows(takes: Iterable[int]) -> list[dict[str, Any]]:
    from nsa.corpus.make import TakeSpec, generate_take
    from nsa.markers import ACTIONS

    return [take_row(spec.take_id, generate_take(spec)[0].astype(np.float64), spec)
            for p in range(8) for action in ACTIONS for take in takes
            for spec in [TakeSpec(p, action, take, 0, 60, SR, 0.3, 1.5, "world")]]


def dist(v: np.ndarray) -> dict[str, float] | None:
    if not v.size:
        return None
    return {"min": float(v.min()), "p5": float(np.percentile(v, 5)), "median": float(np.median(v)),
            "p95": float(np.percentile(v, 95)), "max": float(v.max()), "n_nonzero": int(np.sum(np.abs(v) > 1e-9))}


LATE_S, EARLY_S = 0.3, 0.1   # the rule's "late" (after the clean level's t30) and "early" (before the script)


def decision_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per variant, the live decision (the frame the first event is announced on) against the
    truth: late (> LATE_S after t30), early (> EARLY_S before the script's start), and against N2:
    events lost, decisions more than one frame (and more than six frames, 0.1 s) later."""
    out: dict[str, Any] = {}
    for v in variants():
        rs = [r for r in rows if r[f"decided_{v}"] is not None]
        t30 = np.array([r[f"decided_{v}"] - r["truth"]["level_s"] for r in rs])
        s0 = np.array([r[f"decided_{v}"] - r["truth"]["script_s"] for r in rs])
        out[v] = {"with_event": len(rs), "late": int(np.sum(t30 > LATE_S + 1e-9)),
                  "late_takes": [r["take"] for r, d in zip(rs, t30) if d > LATE_S + 1e-9],
                  "early": int(np.sum(s0 < -EARLY_S - 1e-9)),
                  "early_takes": [r["take"] for r, d in zip(rs, s0) if d < -EARLY_S - 1e-9],
                  "decided_minus_t30_s": dist(t30), "decided_minus_script_s": dist(s0),
                  "lost_vs_N2": [r["take"] for r in rows if r["decided_N2"] is not None and r[f"decided_{v}"] is None],
                  "later_than_N2_by_over_1_frame": [r["take"] for r in rs if r["decided_N2"] is not None
                                                    and r[f"decided_{v}"] > r["decided_N2"] + 1.5 / FPS],
                  "later_than_N2_by_over_6_frames": [r["take"] for r in rs if r["decided_N2"] is not None
                                                     and r[f"decided_{v}"] > r["decided_N2"] + 6.5 / FPS]}
    return out


def take_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    lost = [r["take"] for r in rows if r["events_P"] and not r["events_N2"]]
    both = [r for r in rows if r["start_P"] is not None and r["start_N2"] is not None]
    d = np.array([r["start_N2"] - r["start_P"] for r in both])
    dd = np.array([r["decided_N2"] - r["decided_P"] for r in both])
    edges = (-np.inf, -0.3, -0.1, -1e-9, 1e-9, 0.1 + 1e-9, 0.3 + 1e-9, 1.0, np.inf)
    out = {"takes": len(rows), "with_event_P": sum(bool(r["events_P"]) for r in rows),
           "with_event_N2": sum(bool(r["events_N2"]) for r in rows), "lost": lost,
           "gained": [r["take"] for r in rows if r["events_N2"] and not r["events_P"]],
           "start_delay_s": dist(d), "decision_delay_s": dist(dd),
           "start_delay_histogram": {"edges": [float(e) for e in edges],
                                     "counts": [int(c) for c in np.histogram(d, bins=np.array(edges))[0]]},
           "within_0_1s": int(np.sum(d <= 0.1 + 1e-9)), "over_0_3s": [r["take"] for r in both
                                                                        if r["start_N2"] - r["start_P"] > 0.3 + 1e-9]}
    for what in ("script_s", "level_s"):      # against the voice's true start (task 1)
        for v in variants():
            err = [r[f"start_{v}"] - r["truth"][what] for r in rows if "truth" in r and r[f"start_{v}"] is not None]
            out[f"start_{v}_minus_truth_{what}"] = dist(np.array(err))
            out[f"start_{v}_before_truth_{what}_by_0_1s"] = int(np.sum(np.array(err) < -0.1))
    out["decisions"] = decision_summary(rows)
    return out


# --- voices in room noise (c) -----------------------------------------------------------------
def mix(x: np.ndarray, kind: str, snr_db: float, seed: int | list[int]) -> np.ndarray:
    """``x`` plus ``kind`` noise whose RMS lies ``snr_db`` under the take's, int16 as a WAV."""
    rng = np.random.default_rng([*np.atleast_1d(seed).tolist(), KINDS.index(kind), 0xC28])
    v = noise(kind, len(x), rng, SR)
    rms = float(np.sqrt(np.mean(np.asarray(x, dtype=np.float64) ** 2)))
    y = x + v / np.sqrt(np.mean(v ** 2)) * rms * 10 ** (-snr_db / 20)
    return np.clip(np.round(y * 32767.0), -32768, 32767) / 32767.0


def room_rows(takes: Iterable[int], seeds: tuple[int, ...] = (23, 24, 25),
              replayed: tuple[str, ...] = ("P", "N2")) -> list[dict[str, Any]]:
    from threadpoolctl import threadpool_limits

    from nsa.app.synthesize import bank_and_classifier
    from nsa.corpus.make import TakeSpec, generate_take
    from nsa.hmm.train import default_bank
    from nsa.live.replay import synthesize_clip
    from nsa.markers import ACTIONS

    bank, clf = bank_and_classifier(default_bank(), default="default")
    rows = []
    for p in range(8):
        for ai, action in enumerate(ACTIONS):
            for take in takes:
                spec = TakeSpec(p, action, take, 0, 60, SR, 0.3, 1.5, "world")
                audio = generate_take(spec)[0].astype(np.float64)
                seed = seeds[take % len(seeds)]     # the rule's noise seeds, in turn; the clip in the stream
                for cond in ("clean", "hum50", "babble12"):
                    x = audio if cond == "clean" else mix(audio, cond, 15.0, [seed, p, ai, take])
                    row: dict[str, Any] = {"take": spec.take_id, "cond": cond, "true_action": action,
                                           "noise_seed": None if cond == "clean" else seed, "truth": truth(spec)}
                    for v, extra in variants().items():
                        evs = events_of(detector_input(x, extra), extra)   # the live decision frames
                        row[f"decided_{v}"] = evs[0]["decided"] / FPS if evs else None
                        row[f"start_{v}"] = evs[0]["onset"] / FPS if evs else None
                        if v not in replayed:
                            continue
                        with threadpool_limits(limits=1, user_api="blas"):
                            _, info = synthesize_clip(bank, x, clf, detect=detect_settings(extra))
                        row[f"action_{v}"] = info["action"]
                        row[f"events_{v}"] = len(info["events"])
                        row[f"starts_{v}"] = [ev["start_s"] for ev in info["events"]]
                    rows.append(row)
                print("[room]", spec.take_id, flush=True)
    return rows


def room_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"all": {"decisions": decision_summary(rows)}}
    for cond in ("clean", "hum50", "babble12"):
        rs = [r for r in rows if r["cond"] == cond]
        out[cond] = {"decisions": decision_summary(rs)}
        for v in [v for v in variants() if v not in ("P", "N2") and f"action_{v}" in rs[0]]:
            out[cond][v] = {"same_action_as_N2": sum(r[f"action_{v}"] == r["action_N2"] for r in rs),
                            "correct": sum(r[f"action_{v}"] == r["true_action"] for r in rs),
                            "lost_event_vs_N2": [r["take"] for r in rs if r["events_N2"] and not r[f"events_{v}"]],
                            "differ": [(r["take"], r["action_N2"], r[f"action_{v}"]) for r in rs
                                       if r[f"action_{v}"] != r["action_N2"]]}
        if "action_P" not in rs[0]:
            continue
        both = [r for r in rs if r["starts_P"] and r["starts_N2"]]
        d = [r["starts_N2"][0] - r["starts_P"][0] for r in both]
        out[cond] |= {"clips": len(rs), "same_action": sum(r["action_P"] == r["action_N2"] for r in rs),
                     "correct_P": sum(r["action_P"] == r["true_action"] for r in rs),
                     "correct_N2": sum(r["action_N2"] == r["true_action"] for r in rs),
                     "lost_event": [r["take"] for r in rs if r["events_P"] and not r["events_N2"]],
                     "differ": [(r["take"], r["action_P"], r["action_N2"]) for r in rs if r["action_P"] != r["action_N2"]],
                     "start_delay_max_s": max(d) if d else None, "start_delay_min_s": min(d) if d else None,
                     "over_0_3s": [r["take"] for r in both if r["starts_N2"][0] - r["starts_P"][0] > 0.3 + 1e-9]}
    return out


# --- live onset latency (e) -------------------------------------------------------------------
def latency_rows(seconds: float, rounds: int) -> dict[str, Any]:
    """bench_latency's stream, fed one hop at a time to the live front end (and, for N2, the level
    front end) and detector, as unpaced ``nsa live`` does. Per placed non-speech sound, the first
    onset decided within [start - 0.1 s, end]: latency = the end of that frame's audio plus the
    compute time up to the decision, minus the sound's start (ms)."""
    from bench_latency import make_stream

    from nsa.features import StreamingMfcc
    from nsa.hmm.takes import features_config
    from nsa.live.events import EventDetector, StreamingLevel

    sig, placed = make_stream(seconds, SR, FPS)
    hop = SR // FPS
    cfg = features_config()
    sounds = [(pl.start_s, pl.end_s) for pl in placed if pl.label != "speech"]
    out: dict[str, Any] = {"seconds": seconds, "rounds": rounds, "sounds": len(sounds),
                           "frame_us": {v: [] for v in variants()}, "latency_ms": {},
                           "latency_ms_rounds": {v: [] for v in variants()}}   # (latency_ms: the last round's)
    for _ in range(rounds):
        for name, extra in variants().items():
            m = StreamingMfcc(SR, FPS, cfg, normalise=False)
            det = EventDetector(fps=FPS, **detect_settings(extra))
            lev = StreamingLevel(SR, FPS, cfg) if det.reads_level else None
            decided, times = [], []
            for i in range(0, len(sig), hop):
                t0 = time.perf_counter()
                block = sig[i:i + hop]
                frames = m.push(block)
                levels = None if lev is None else lev.push(block)
                for k, a in enumerate(frames):
                    if det.push(float(a[0]), False, None if levels is None else float(levels[k])) == "onset":
                        decided.append(((det.t) / FPS, time.perf_counter() - t0))
                times.append(time.perf_counter() - t0)
            lat = []
            for a, b in sounds:
                hit = [t_end + c for t_end, c in decided if a - 0.1 <= t_end <= b]
                lat.append(None if not hit else (hit[0] - a) * 1e3)
            out["frame_us"][name].append(float(np.mean(times) * 1e6))
            out["latency_ms"][name] = lat
            out["latency_ms_rounds"][name].append(lat)
    summ: dict[str, Any] = {}
    for name in variants():
        v = np.array([x for x in out["latency_ms"][name] if x is not None])
        summ[name] = {"found": int(v.size), "p50_ms": float(np.percentile(v, 50)) if v.size else None,
                      "p95_ms": float(np.percentile(v, 95)) if v.size else None,
                      "us_per_frame": float(np.median(out["frame_us"][name]))}
        pooled = np.array([x for lat in out["latency_ms_rounds"][name] for x in lat if x is not None])
        summ[name] |= {"found_pooled": int(pooled.size),   # every round's sounds, not only the last round's
                       "p50_ms_pooled": float(np.percentile(pooled, 50)) if pooled.size else None,
                       "p95_ms_pooled": float(np.percentile(pooled, 95)) if pooled.size else None}
    both = [(a, b) for a, b in zip(out["latency_ms"]["P"], out["latency_ms"]["N2"]) if a is not None and b is not None]
    if summ["P"]["p50_ms"] is not None and summ["N2"]["p50_ms"] is not None:
        summ["N2_minus_P_ms"] = {"p50": summ["N2"]["p50_ms"] - summ["P"]["p50_ms"],
                                 "p95": summ["N2"]["p95_ms"] - summ["P"]["p95_ms"],
                                 "per_sound_median": float(np.median([b - a for a, b in both])) if both else None,
                                 "per_sound_max": float(np.max([b - a for a, b in both])) if both else None}
    for name in [v for v in variants() if v not in ("P", "N2")]:   # (e): a variant against N2, ms
        diff = {}
        for key in ("p50_ms", "p95_ms", "p50_ms_pooled", "p95_ms_pooled"):
            if summ[name][key] is not None and summ["N2"][key] is not None:
                diff[key.replace("_ms", "")] = summ[name][key] - summ["N2"][key]
        summ[f"{name}_minus_N2_ms"] = diff
    out["summary"] = summ
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", nargs="+", default=["noise", "corpus"],
                    choices=["design", "noise", "replay", "corpus", "room", "latency"])
    ap.add_argument("--json", default=None, help="write every row here")
    ap.add_argument("--noise-seeds", type=int, nargs="+", default=[23, 24, 25])
    ap.add_argument("--room-takes", type=int, nargs="+", default=[25, 26, 27, 28])
    ap.add_argument("--replayed", nargs="+", default=["P", "N2"], help="variants (c) replays for their action")
    args = ap.parse_args(argv)
    out: dict[str, Any] = {"variants": variants(), "detect": detect_settings({}), "loadavg_start": os.getloadavg()}
    t0 = time.time()
    if "design" in args.only:
        rows = noise_rows((100, 101, 102), (SR,))
        out["design_noise"] = rows
        out["design_noise_summary"] = noise_summary(rows)
        print(json.dumps(out["design_noise_summary"]), flush=True)
        takes = generated_rows(range(17, 25))
        out["design_takes"] = takes
        out["design_takes_summary"] = take_summary(takes)
        print(json.dumps(out["design_takes_summary"]), flush=True)
    if "noise" in args.only:
        rows = noise_rows(tuple(args.noise_seeds), RATES)
        out["noise"] = rows
        out["noise_summary"] = noise_summary(rows)
        print(json.dumps(out["noise_summary"], indent=1), flush=True)
    if "replay" in args.only:
        out["replay"] = replay_rows(tuple(args.noise_seeds))
        out["replay_summary"] = {v: {"clips": len(out["replay"]), "animated": sum(r[f"animated_{v}"] for r in out["replay"]),
                                     "events": sum(r[f"events_{v}"] for r in out["replay"])} for v in variants()}
        print(json.dumps(out["replay_summary"]), flush=True)
    if "corpus" in args.only:
        rows = corpus_rows()
        out["corpus"] = rows
        out["corpus_summary"] = take_summary(rows)
        print(json.dumps(out["corpus_summary"], indent=1), flush=True)
    if "room" in args.only:
        rows = room_rows(tuple(args.room_takes), tuple(args.noise_seeds), tuple(args.replayed))
        out["room"] = rows
        out["room_summary"] = room_summary(rows)
        print(json.dumps(out["room_summary"], indent=1), flush=True)
    if "latency" in args.only:
        out["latency"] = latency_rows(60.0, 5)
        out["latency"]["loadavg"] = os.getloadavg()
        print(json.dumps(out["latency"]["summary"]), "load", out["latency"]["loadavg"], flush=True)
    out["seconds"] = time.time() - t0
    out["loadavg_end"] = os.getloadavg()
    print(f"{out['seconds']:.0f} s, load {out['loadavg_end']}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))


if __name__ == "__main__":
    main()
