"""Study for a V4 front end (not shipped): can a gain-free cue tell a voice from a noise floor
right after digital silence?

Why: under ``floors = "relative"`` (no absolute level) a noise-gated voice and a stationary noise
floor look the same right after a run of exact zeros: each is its own first floor
(docs/results/real_voices.md, "Session 26: L"). This script measures five cues that a gain cannot
move (four named before measuring, one after), over the first N ms after each digital-zero run, on synthetic and default-corpus audio only:

- ``E``: spread of the frame energy, p90 - p10 in dB (a voice rises and falls, a floor does not);
- ``F``: spectral flux, mean RMS of the dB mel-spectrum difference between consecutive frames;
- ``M``: share of the energy envelope's variance at 2-10 Hz (syllable-rate modulation);
- ``S``: spectral flatness of the mel band powers (expected to fail: hum is not flat, breath is);
- ``R`` (added after the first four failed, so exploratory): 1 if the stretch falls back to digital
  silence within N ms (a gate is at work, so what it let through is above its threshold), else 0.

Cases (the rule and their choice: /tmp/nsa_coord/L_notes.md, round 2, 09:59 UTC):
(i) voices after zeros, which must start an event: the 13 default-corpus takes that start no event
under V3, and held-out takes P03_laugh_09 and P04_cry_09. A take is read as voice if any of its
segments is. (ii) zeros, then stationary noise. (iii) noise, then zeros, then noise. Both use white,
pink, babble (12 talkers) and hum at -90..-20 dBFS, quantised to int16, and must not read as voice.
Extras, reported but not used for the threshold: (i') every segment of the other gated corpus takes;
(iv) gated noise, and 4-talker babble; (v, added with R) a floor with 20 ms
digital-zero dropouts.

Output: a JSON of every segment's cues, plus a printed table. For each cue and N it gives:
- the margin (the weakest voice take minus the strongest noise segment);
- the fewest-errors threshold, with its misses and false starts, overall and at each level;
- the misses with no false start, and the false starts when every voice is found.
It also gives R's wait from the first sound to its decision.

    .venv/bin/python tools/floor_cue_study.py --out /tmp/L_floor_cues.json
"""
from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path
from typing import Any

import numpy as np

SR = 48000
HOP_S, WIN_S = 0.010, 0.020
BAND_HZ = (100.0, 3800.0)          # front end 2's band
N_MEL = 40
ZERO_RUN_S = 0.010                 # a digital-zero run: at least 10 ms of exact zeros
MIN_SIGNAL_S = 0.030               # a segment shorter than this gives no reading
NS_MS = (100, 200, 300, 500)
LEVELS_DBFS = tuple(range(-90, -19, 10))
KINDS = ("white", "pink", "babble", "hum")
SEEDS = (0, 1, 2)
CUES = ("E", "F", "M", "S", "R")
CORPUS_NAME = "corpus-v4-p8-t8-s0"   # the default corpus (built by any first `nsa` run)
# The default-corpus takes whose energy column starts no live-detector event under floors="relative"
# (C, session 26: every take, batch mfcc, EventDetector()); all are 73-96 % exact zeros.
NO_EVENT_UNDER_V3 = ("P02_cry_04", "P02_cry_05", "P03_sneeze_02", "P04_cry_05", "P04_sneeze_03", "P05_laugh_05",
                     "P05_laugh_06", "P06_laugh_03", "P06_sneeze_04", "P07_laugh_01", "P08_sneeze_03", "P08_sneeze_08",
                     "P08_yawn_07")
HELD_OUT = (("P03", 2, "laugh", 9), ("P04", 3, "cry", 9))


def _mel_matrix(n_fft: int) -> np.ndarray:
    def mel(f: np.ndarray | float) -> Any:
        return 2595.0 * np.log10(1.0 + np.asarray(f) / 700.0)

    edges = 700.0 * (10 ** (np.linspace(mel(BAND_HZ[0]), mel(BAND_HZ[1]), N_MEL + 2) / 2595.0) - 1.0)
    freqs = np.fft.rfftfreq(n_fft, 1.0 / SR)
    W = np.zeros((N_MEL, freqs.size))
    for b in range(N_MEL):
        lo, c, hi = edges[b], edges[b + 1], edges[b + 2]
        W[b] = np.clip(np.minimum((freqs - lo) / (c - lo), (hi - freqs) / (hi - c)), 0.0, None)
    return W


WIN = int(WIN_S * SR)
HOP = int(HOP_S * SR)
MEL = _mel_matrix(WIN)
HANN = np.hanning(WIN)


def segments(x: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) of each stretch of signal that follows a run of >= ZERO_RUN_S exact zeros
    (or the file's start, if it starts with zeros); end = the next such run or the file's end."""
    z = x == 0
    run = int(ZERO_RUN_S * SR)
    d = np.diff(np.concatenate([[0], z.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    runs = [(s, e) for s, e in zip(starts, ends) if e - s >= run]
    out = []
    for i, (_, e) in enumerate(runs):
        nxt = runs[i + 1][0] if i + 1 < len(runs) else len(x)
        if e < len(x) and nxt - e >= int(MIN_SIGNAL_S * SR):
            out.append((int(e), int(nxt)))
    return out


def cues(seg: np.ndarray) -> dict[str, float] | None:
    """The four cues over one stretch of signal; None when it holds fewer than 2 frames."""
    n = 1 + (len(seg) - WIN) // HOP if len(seg) >= WIN else 0
    if n < 2:
        return None
    idx = np.arange(WIN)[None, :] + HOP * np.arange(n)[:, None]
    spec = np.abs(np.fft.rfft(seg[idx] * HANN, axis=1)) ** 2
    bands = spec @ MEL.T                                   # (n, N_MEL) band powers
    energy = bands.sum(axis=1)
    top = float(bands.max())
    if top <= 0.0:
        return None
    # Relative floors only: 80 dB below the stretch's own loudest band, so a gain moves nothing.
    db = 10.0 * np.log10(np.maximum(bands, top * 1e-8))
    e_db = 10.0 * np.log10(np.maximum(energy, energy.max() * 1e-8))
    spread = float(np.percentile(e_db, 90) - np.percentile(e_db, 10))
    flux = float(np.mean(np.sqrt(np.mean(np.diff(db, axis=0) ** 2, axis=1))))
    env = energy / energy.mean() - 1.0
    pg = np.abs(np.fft.rfft(env * np.hanning(n))) ** 2
    f = np.fft.rfftfreq(n, HOP_S)
    mod = float(pg[(f >= 2.0) & (f <= 10.0)].sum() / max(pg[1:].sum(), 1e-30))
    b = np.maximum(bands, top * 1e-8)
    flat = float(np.mean(np.exp(np.mean(np.log(b), axis=1)) / b.mean(axis=1)))
    return {"E": spread, "F": flux, "M": mod, "S": flat}


def readings(x: np.ndarray, **tags: Any) -> list[dict[str, Any]]:
    rows = []
    for k, (s, e) in enumerate(segments(x)):
        for N in NS_MS:
            c = cues(x[s:min(e, s + int(N * SR / 1000))])
            if c is not None:
                # R: the stretch ends in digital silence again within N ms (a gate at work), not at the file's end.
                c["R"] = float(e < len(x) and e - s <= N * SR / 1000)
                rows.append({**tags, "segment": k, "start_s": s / SR, "length_s": (e - s) / SR, "N_ms": N, **c})
    return rows


def noise(kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    from nsa.corpus.channel import babble

    if kind == "white":
        return rng.standard_normal(n)
    if kind == "pink":
        X = np.fft.rfft(rng.standard_normal(n))
        f = np.fft.rfftfreq(n, 1.0 / SR)
        X[1:] /= np.sqrt(f[1:])
        X[0] = 0.0
        return np.fft.irfft(X, n)
    if kind.startswith("babble"):
        return babble(n, SR, rng, talkers=int(kind[6:] or 12))
    if kind == "hum":
        t = np.arange(n) / SR
        ph = rng.uniform(0, 2 * np.pi, 4)
        h = sum(np.sin(2 * np.pi * 50.0 * (k + 1) * t + ph[k]) / (k + 1) for k in range(4))
        return h / np.std(h) + 10 ** (-30 / 20) * rng.standard_normal(n)
    raise ValueError(f"unknown noise kind {kind!r}")


def at_level(v: np.ndarray, dbfs: float) -> np.ndarray:
    """RMS at ``dbfs`` re full scale 1.0, quantised to int16 as a WAV holds it (so the quietest
    floors hold exact zeros of their own: the one way a level can reach a gain-free cue)."""
    v = v / np.sqrt(np.mean(v ** 2)) * 10 ** (dbfs / 20)
    return np.clip(np.round(v * 32767.0), -32768, 32767) / 32767.0


def synthetic_rows(kinds: tuple[str, ...], case: str) -> list[dict[str, Any]]:
    from nsa.corpus.channel import noise_gate

    rows = []
    for kind in kinds:
        for lvl in LEVELS_DBFS:
            for seed in SEEDS:
                rng = np.random.default_rng([seed, LEVELS_DBFS.index(lvl), kinds.index(kind), 0xF100])
                z = np.zeros(int(0.5 * SR))
                if case == "ii":
                    x = np.concatenate([z, at_level(noise(kind, 2 * SR, rng), lvl)])
                elif case == "iii":
                    x = np.concatenate([at_level(noise(kind, SR, rng), lvl), z, at_level(noise(kind, SR, rng), lvl)])
                elif case == "v":   # a floor with 20 ms dropouts (packet loss, USB underrun) every 150-400 ms
                    x = at_level(noise(kind, 3 * SR, rng), lvl)
                    t = int(rng.uniform(0.15, 0.4) * SR)
                    while t < len(x):
                        x[t:t + int(0.02 * SR)] = 0.0
                        t += int(rng.uniform(0.15, 0.4) * SR)
                    x = np.concatenate([z, x])
                else:   # iv: noise through a gate at 0 / 3 dB over its own RMS (bursts of noise)
                    over = 3.0 * (seed % 2)
                    v = at_level(noise(kind, 3 * SR, rng), lvl)
                    x = np.concatenate([z, noise_gate(v, np.sqrt(np.mean(v ** 2)) * 10 ** (over / 20), SR)])
                    x = np.round(x * 32767.0) / 32767.0
                tags = {"case": case, "kind": kind, "level_dbfs": lvl, "seed": seed, "take": f"{kind}{lvl}s{seed}"}
                rows += readings(x, **tags)
    return rows


def voice_rows() -> list[dict[str, Any]]:
    from nsa.corpus.make import TakeSpec, generate_take
    from nsa.io.audio import load_audio
    from nsa.paths import cache_dir

    files = sorted(glob.glob(str(cache_dir() / CORPUS_NAME / "audio" / "*.wav")))
    if not files:
        raise SystemExit(f"no default corpus under {cache_dir() / CORPUS_NAME}: run any nsa command once to build it")
    rows = []
    for f in files:
        name = Path(f).stem
        x = load_audio(f, sr=SR, warn_clipping=False).samples.astype(float)
        if not np.any(x == 0):
            continue
        case = "i" if name in NO_EVENT_UNDER_V3 else "i'"
        rows += readings(x, case=case, kind="corpus", level_dbfs=None, seed=0, take=name)
    for name, p, action, take in HELD_OUT:
        x = generate_take(TakeSpec(p, action, take, 0, 60, SR, 0.3, 1.5, "world"))[0].astype(float)
        rows += readings(x, case="i", kind="held-out", level_dbfs=None, seed=0, take=f"{name}_{action}_{take:02d}")
    return rows


def per_take_max(rows: list[dict[str, Any]], cue: str, N: int, case: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for r in rows:
        if r["case"] == case and r["N_ms"] == N:
            out[r["take"]] = max(out.get(r["take"], -np.inf), r[cue])
    return out


def separation(rows: list[dict[str, Any]], cue: str, N: int) -> dict[str, Any]:
    """Voice = cue above threshold (for S: below; a flat spectrum is the noise side)."""
    sign = -1.0 if cue == "S" else 1.0
    signed = [{**r, cue: sign * r[cue]} for r in rows]
    voice = per_take_max(signed, cue, N, "i")
    noise_rows = [r for r in rows if r["case"] in ("ii", "iii") and r["N_ms"] == N]
    nz = np.array([sign * r[cue] for r in noise_rows])
    vz = np.array(list(voice.values()))
    cands = np.unique(np.concatenate([vz, nz, [np.inf]]))   # inf: "never voice" is a threshold too
    best = min(cands, key=lambda t: (int(np.sum(vz < t) + np.sum(nz >= t)), -t))
    per_level = {}
    for lvl in LEVELS_DBFS:
        sel = np.array([sign * r[cue] for r in noise_rows if r["level_dbfs"] == lvl])
        per_level[lvl] = int(np.sum(sel >= best))
    extra = {}
    for case in ("i'",):
        v = np.array(list(per_take_max(signed, cue, N, case).values()))
        extra[case] = f"{int(np.sum(v < best))}/{v.size} miss"
    for case, kind in [("iv", k) for k in ("white", "pink", "babble4")] + [("v", k) for k in KINDS]:
        v = np.array([sign * r[cue] for r in rows if r["case"] == case and r["kind"] == kind and r["N_ms"] == N])
        extra[f"{case} {kind}"] = f"{int(np.sum(v >= best))}/{v.size} start"
    # Margin in the cue's own units, positive when every voice take clears every noise segment.
    return {"cue": cue, "N_ms": N, "margin": float(vz.min() - nz.max()),
            "threshold": float(sign * best), "voice_takes": int(vz.size), "noise_segments": int(nz.size),
            "voice_misses": int(np.sum(vz < best)), "false_starts": int(np.sum(nz >= best)),
            # The two operating points that matter: no floor ever starts, or every voice starts.
            "misses_with_no_false_start": int(np.sum(vz <= nz.max())),
            "false_starts_finding_every_voice": int(np.sum(nz >= vz.min())),
            "false_starts_per_level": per_level, "voice_min": float(sign * vz.min()), "noise_max": float(sign * nz.max()),
            "extras": extra}


def gate_decision_delays(rows: list[dict[str, Any]], N: int) -> list[float | None]:
    """Per (i) take: ms from its first sound to the end of its first stretch that R reads as gated
    (when a V4 using R could start the event); None when no stretch is."""
    out = []
    for take in sorted({r["take"] for r in rows if r["case"] == "i"}):
        rs = [r for r in rows if r["take"] == take and r["N_ms"] == N]
        first = min(r["start_s"] for r in rs)
        ends = [r["start_s"] + r["length_s"] for r in rs if r["R"] == 1.0]
        out.append(round(1000 * (min(ends) - first)) if ends else None)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/L_floor_cues.json")
    args = ap.parse_args()
    rows = voice_rows()
    rows += synthetic_rows(KINDS, "ii")
    # (iii)'s first stretch follows no zeros (the file starts with noise): segments() never yields it,
    # so every (iii) row is the stretch after the inner zeros.
    rows += synthetic_rows(KINDS, "iii")
    rows += synthetic_rows(("white", "pink", "babble4"), "iv")
    rows += synthetic_rows(KINDS, "v")
    table = [separation(rows, c, N) for c in CUES for N in NS_MS]
    Path(args.out).write_text(json.dumps({"rows": rows, "table": table}, default=str))
    print("cue N_ms margin threshold voice_min noise_max misses/15 false_starts/N "
          "misses_with_no_false_start false_starts_finding_every_voice per_level extras")
    for t in table:
        print(t["cue"], t["N_ms"], f"{t['margin']:.3f}", f"{t['threshold']:.3f}", f"{t['voice_min']:.3f}",
              f"{t['noise_max']:.3f}", f"{t['voice_misses']}/{t['voice_takes']}",
              f"{t['false_starts']}/{t['noise_segments']}", t["misses_with_no_false_start"],
              t["false_starts_finding_every_voice"], t["false_starts_per_level"], t["extras"])
    for N in NS_MS:
        print(f"R, N={N} ms: first sound -> gate decision (ms) per (i) take:",
              sorted(gate_decision_delays(rows, N), key=lambda v: (v is None, v or 0)))


if __name__ == "__main__":
    main()
