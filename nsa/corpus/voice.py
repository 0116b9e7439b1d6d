"""Source-filter voice at audio rate, driven by the same script as the face.

Source: a Rosenberg glottal pulse train on the script's f0 contour with cycle-to-cycle jitter
and shimmer, aspiration noise (breathy voicing pulsed by the glottis, and 'h'), ingressive
inhalation noise, and a broadband frication burst (sneeze). Filter: a cascade of five formant
resonators whose F1/F2 follow jaw opening, lip spreading and rounding, scaled by the
performer's vocal-tract length, updated every 10 ms.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, sosfilt
from scipy.signal._sosfilt import _sosfilt  # sosfilt's own kernel (scipy pinned exactly in pyproject.toml)

from nsa.corpus.actions import Script
from nsa.corpus.performer import Performer

BLOCK = 480  # samples per formant update at 48 kHz (10 ms; scaled with the rate)
NOISE_FLOOR = 3e-4  # room + preamp noise, RMS of full scale (about -70 dBFS)


def formants(jaw: np.ndarray, spread: np.ndarray, rnd: np.ndarray, depress: np.ndarray,
             vtl_cm: float) -> np.ndarray:
    """(n, 5) formant frequencies (Hz) of a vocal tract of length ``vtl_cm``."""
    k = 17.0 / vtl_cm
    f1 = 280 + 520 * jaw + 80 * spread - 60 * rnd - 40 * depress
    f2 = 1150 + 650 * spread - 500 * rnd + 150 * jaw - 100 * depress
    f3 = 2450 + 150 * spread - 250 * rnd
    f4 = np.full_like(f1, 3400.0)
    f5 = np.full_like(f1, 4400.0)
    f = np.stack([f1, f2, f3, f4, f5], axis=1) * k
    f[:, 1] = np.maximum(f[:, 1], f[:, 0] + 250)
    return f


def _resonators(freqs: np.ndarray, bws: np.ndarray, sr: int) -> np.ndarray:
    """(n, 5, 6) second-order sections with unit gain at DC (Klatt resonators)."""
    r = np.exp(-np.pi * bws / sr)
    c = 2 * r * np.cos(2 * np.pi * freqs / sr)
    sos = np.zeros(freqs.shape + (6,))
    sos[..., 0] = 1 - c + r * r
    sos[..., 3] = 1.0
    sos[..., 4] = -c
    sos[..., 5] = r * r
    return sos


def _glottal(phase: np.ndarray, open_q: float = 0.45, close_q: float = 0.16) -> np.ndarray:
    """Rosenberg flow pulse at phase fraction in [0, 1), differentiated for lip radiation."""
    p = phase % 1.0
    flow = np.where(p < open_q, 0.5 * (1 - np.cos(np.pi * p / open_q)),
                    np.where(p < open_q + close_q, np.cos(0.5 * np.pi * (p - open_q) / close_q), 0.0))
    return np.diff(flow, prepend=flow[0])


def formant_cascade(sos: np.ndarray, excitation: np.ndarray, block: int) -> np.ndarray:
    """``excitation`` (n,) through the time-varying cascade ``sos`` (nb, sections, 6): block ``b``
    of ``block`` samples through ``sos[b]``, the filter state carried from block to block.

    The same numbers as ``sosfilt(sos[b], excitation[block b], zi=zi)`` block by block, from the
    same kernel (scipy's ``_sosfilt``, which ``sosfilt`` calls after validating, copying and
    moving axes): those steps cost ~0.2 ms a call, ~10x the filtering of a 10 ms block, and a
    take has hundreds of blocks (docs/results/first_use.md)."""
    x = np.asarray(excitation, dtype=np.float64)
    sos = np.ascontiguousarray(sos, dtype=np.float64)
    out = x.copy()  # C-contiguous, filtered in place block by block
    zi = np.zeros((1, sos.shape[1], 2))
    for b in range(len(sos)):
        seg = out[b * block:(b + 1) * block]
        if not seg.any() and np.abs(zi).max() < 1e-9:
            seg[:] = 0.0  # silence in, silence out (as +0.0): skip the filter call
            continue
        _sosfilt(sos[b], seg[None], zi)
    return out


def synthesize(perf: Performer, script: Script, sr: int, n_samples: int,
               rng: np.random.Generator, open_q: float = 0.45, close_q: float = 0.16,
               frication_hz: tuple[float, float] = (1500.0, 9000.0)) -> np.ndarray:
    """The take's audio (n_samples,) float32; the voice follows the script with no lag.

    ``perf`` needs only the voice traits (``f0``, ``vtl_cm``, ``jitter``, ``shimmer``,
    ``breathiness``, ``loudness``; ``nsa.corpus.voice_world.Speaker`` has them too);
    ``open_q``/``close_q``: the glottal pulse's open and closing quotients (pressed to breathy
    phonation), ``frication_hz`` the sneeze burst's noise band; the corpus's performers all use
    the defaults. Any ``sr`` from 16 kHz up: the formants update every 10 ms and the frication
    band stops below Nyquist (at 48 kHz exactly the corpus's ``BLOCK`` and band)."""
    t = np.arange(n_samples) / sr
    tc = script.t
    at = {k: np.interp(t, tc, script.tracks[k]) for k in
          ("voicing", "f0_rel", "aspiration", "frication", "inhale")}
    # Jitter: a random f0 factor per glottal cycle (approximated on a grid at the modal f0).
    jit_n = int(n_samples / sr * perf.f0 * 2) + 2
    jit = np.interp(t, np.linspace(0, n_samples / sr, jit_n), rng.normal(0, perf.jitter, jit_n))
    f0 = perf.f0 * at["f0_rel"] * (1 + jit)
    phase = np.cumsum(f0) / sr
    cycle = phase.astype(np.int64)
    shimmer = 1 + perf.shimmer * rng.standard_normal(cycle[-1] + 2)[cycle]
    pulse = _glottal(phase, open_q, close_q) * shimmer * (sr / perf.f0 / 20.0)
    voiced = at["voicing"] * pulse
    p = phase % 1.0
    breath = perf.breathiness * at["voicing"] * (0.3 + (p < 0.5)) * rng.standard_normal(n_samples) * 0.25
    asp = at["aspiration"] * rng.standard_normal(n_samples) * 0.35
    hp = butter(2, 600, "highpass", fs=sr, output="sos")
    inh = at["inhale"] * sosfilt(hp, rng.standard_normal(n_samples)) * 0.15
    excitation = voiced + breath + asp + inh

    # Formants per block from the articulators at the block's centre.
    block = BLOCK * sr // 48000
    nb = -(-n_samples // block)
    tb = (np.arange(nb) * block + block / 2) / sr
    tr = script.tracks
    g = lambda k: np.interp(tb, tc, tr[k])  # noqa: E731
    spread = np.clip(0.7 * g("lip_corner_pull") + 0.8 * g("lip_stretch"), 0, 1)
    f = formants(g("jaw_open").clip(0, 1), spread, g("lip_round").clip(0, 1),
                 g("lip_corner_depress").clip(0, 1), perf.vtl_cm)
    bw = np.array([70.0, 90.0, 140.0, 220.0, 350.0]) * (1 + perf.breathiness)
    out = formant_cascade(_resonators(f, np.broadcast_to(bw, f.shape), sr), excitation, block)
    # The poles above F5 that a five-formant cascade leaves out (Klatt's higher-pole correction),
    # crudely: a little of the excitation above 4 kHz in parallel.
    out += 0.08 * sosfilt(butter(2, 4000, "highpass", fs=sr, output="sos"), excitation)
    bp = butter(2, [frication_hz[0], min(frication_hz[1], 0.45 * sr)], "bandpass", fs=sr, output="sos")
    out += at["frication"] * sosfilt(bp, rng.standard_normal(n_samples)) * 0.9
    out *= 0.25 * perf.loudness * rng.uniform(0.8, 1.25)
    out += NOISE_FLOOR * rng.standard_normal(n_samples)
    peak = np.abs(out).max()
    if peak > 0.95:  # a performer too close to the mic: the engineer turns the gain down
        out *= 0.95 / peak
    return out.astype(np.float32)
