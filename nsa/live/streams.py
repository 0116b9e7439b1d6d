"""Synthetic continuous streams with known events, for the fake source, tests and the soak bench.

A stream is a steady background noise with clips (laughs, sneezes, ...) and speech-like babble
placed at known times, so detection can be scored: onset error, one event per clip, and events
raised by babble.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.signal import butter, sosfilt


@dataclass(frozen=True)
class Placed:
    label: str          # the clip's label, or "speech" for babble
    start_s: float      # where the sound becomes clear: within 20 dB of the clip's loudest 5 ms
    end_s: float


def sound_onset(x: np.ndarray, sr: int, rel_db: float = 20.0, hop_s: float = 0.005) -> float:
    """Seconds into ``x`` where it first comes within ``rel_db`` of its loudest 5 ms block."""
    hop = max(1, int(hop_s * sr))
    n = len(x) // hop
    if n == 0:
        return 0.0
    e = 10 * np.log10(np.mean(x[:n * hop].reshape(n, hop).astype(np.float64) ** 2, axis=1) + 1e-20)
    return float(np.argmax(e > e.max() - rel_db) * hop / sr)


def speech_like(duration_s: float, sr: int, rng: np.random.Generator, level: float = 0.05) -> np.ndarray:
    """Babble: voiced syllables at a talker's 4-5 Hz rate, gliding f0, band-passed noise bursts
    for consonants; steadier in level and rhythm than laughter, with no long inhalations."""
    n = int(duration_s * sr)
    out = np.zeros(n)
    pos = 0.0
    while pos < duration_s:
        syl = rng.uniform(0.12, 0.28)
        a, b = int(pos * sr), min(n, int((pos + syl) * sr))
        if b > a:
            f0 = rng.uniform(100, 220) * (1 + 0.1 * np.linspace(-1, 1, b - a) * rng.choice([-1, 1]))
            phase = 2 * np.pi * np.cumsum(f0) / sr
            voiced = sum(np.sin(k * phase) / k for k in range(1, 12))
            env = np.sin(np.pi * np.linspace(0, 1, b - a)) ** 2
            out[a:b] += voiced * env
            if rng.random() < 0.4:
                c = min(b - a, int(0.04 * sr))
                out[a:a + c] += rng.normal(0, 0.5, c)
        pos += syl + rng.uniform(0.02, 0.08)
    sos = butter(4, [150, 4000], btype="band", fs=sr, output="sos")
    out = sosfilt(sos, out)
    out *= level / (np.sqrt(np.mean(out ** 2)) + 1e-12)
    return out.astype(np.float32)


def mixed_stream(clips: Sequence[tuple[str, np.ndarray]], sr: int, rng: np.random.Generator, *,
                 total_s: float, gap_s: tuple[float, float] = (1.5, 4.0), speech_fraction: float = 0.25,
                 speech_s: tuple[float, float] = (1.0, 3.0), noise_rms: float = 1e-3,
                 peak: float = 0.5) -> tuple[np.ndarray, list[Placed]]:
    """Background noise of ``noise_rms`` with ``clips`` (label, mono samples at ``sr``) drawn at
    random and babble segments (``speech_fraction`` of the placements) separated by silent gaps,
    until ``total_s``. Each clip is scaled to ``peak``. Returns (signal float32, placements)."""
    n = int(total_s * sr)
    sig = rng.normal(0.0, noise_rms, n).astype(np.float32)
    placed: list[Placed] = []
    pos = rng.uniform(*gap_s)
    while True:
        if rng.random() < speech_fraction:
            label, x = "speech", speech_like(rng.uniform(*speech_s), sr, rng)
        else:
            label, x = clips[int(rng.integers(len(clips)))]
            x = np.asarray(x, dtype=np.float32)
            x = x * (peak / (np.abs(x).max() + 1e-12))
        a = int(pos * sr)
        if a + len(x) > n:
            break
        sig[a:a + len(x)] += x
        start = pos + sound_onset(x, sr)
        placed.append(Placed(label, start, pos + len(x) / sr))
        pos += len(x) / sr + rng.uniform(*gap_s)
    return sig, placed


def match_events(placed: Sequence[Placed], onsets_s: Sequence[float], offsets_s: Sequence[float | None],
                 tolerance_s: float = 0.25) -> dict[str, object]:
    """Score detected events against placements: per placement, the events overlapping it; onset
    error of the first one; events overlapping nothing are false alarms."""
    used = set()
    errs: list[float] = []
    by_label: dict[str, list[float]] = {}
    per_label: dict[str, dict[str, Any]] = {}
    for p in placed:
        hits = [i for i, (on, off) in enumerate(zip(onsets_s, offsets_s))
                if on < p.end_s + tolerance_s and (off is None or off > p.start_s - tolerance_s)]
        used.update(hits)
        d = per_label.setdefault(p.label, {"placed": 0, "detected": 0, "single": 0})
        d["placed"] += 1
        if hits:
            d["detected"] += 1
            d["single"] += len(hits) == 1
            if p.label != "speech":
                errs.append(onsets_s[hits[0]] - p.start_s)
                by_label.setdefault(p.label, []).append(abs(errs[-1]))
    for lab, v in by_label.items():
        per_label[lab]["onset_error_ms_median"] = float(np.median(v) * 1e3)
        per_label[lab]["onset_error_ms_max"] = float(np.max(v) * 1e3)
    e = np.abs(np.asarray(errs)) if errs else np.array([np.nan])
    return {"per_label": per_label, "false_alarms": len(onsets_s) - len(used),
            "onset_error_ms": {"median": float(np.median(e) * 1e3), "p95": float(np.percentile(e, 95) * 1e3),
                               "max": float(np.max(e) * 1e3), "n": len(errs)}}
