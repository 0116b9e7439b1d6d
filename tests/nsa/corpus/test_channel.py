"""The channel model: draws inside the documented ranges, each stage doing what it says (SNR,
RT60, band limit, gate, clipping), seeded, and wired into make_corpus without touching motion."""

from __future__ import annotations

import json

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.corpus import make_corpus
from nsa.corpus.channel import (CHANNEL_RANGES, SAMPLE_RATES, Channel, active_level, add_noise,
                                apply_channel, draw_channel, noise_gate, room_ir)
from nsa.dataset import Dataset
from nsa.io.audio import load_audio
from nsa.io.mocap import read_motion

SR = 48000


@settings(derandomize=True, max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_draws_stay_inside_the_documented_ranges(seed: int) -> None:
    ch = draw_channel(np.random.default_rng(seed))
    r = CHANNEL_RANGES
    for key, value in ch.to_dict().items():
        if key in r and isinstance(r[key], tuple):
            lo, hi = r[key]
            assert lo <= value <= hi, (key, value)
    if ch.sample_rate is not None:
        assert ch.sample_rate in SAMPLE_RATES
    if ch.codec_lowpass_hz is not None:
        assert ch.codec_lowpass_hz < 0.45 * ch.sample_rate


def test_draws_cover_the_ranges() -> None:
    """Over many takes every stage occurs and the ranges are used end to end."""
    rng = np.random.default_rng(0)
    chans = [draw_channel(rng) for _ in range(2000)]
    snr = [c.snr_db for c in chans if c.snr_db is not None]
    rt = [c.rt60_s for c in chans if c.rt60_s is not None]
    assert min(snr) < 6 and max(snr) > 34 and min(rt) < 0.12 and max(rt) > 0.78
    assert {c.sample_rate for c in chans} >= set(SAMPLE_RATES)
    frac = lambda pred: np.mean([pred(c) for c in chans])  # noqa: E731
    assert 0.05 < frac(lambda c: c == Channel()) < 0.15
    assert 0.02 < frac(lambda c: c.clip_over_db is not None) < 0.08
    assert 0.2 < frac(lambda c: c.noise == "babble") < 0.5


def _voice(rng: np.random.Generator, seconds: float = 2.0) -> np.ndarray:
    t = np.arange(int(seconds * SR)) / SR
    env = (np.sin(2 * np.pi * 3 * t) > 0.2) * (t > 0.3) * (t < seconds - 0.3)
    return 0.3 * env * np.sin(2 * np.pi * 220 * t) * (1 + 0.3 * rng.standard_normal(t.size))


def test_noise_lands_at_the_requested_snr(rng: np.random.Generator) -> None:
    x = _voice(rng)
    for kind in ("stationary", "babble"):
        for snr in (5.0, 20.0, 35.0):
            y, rms = add_noise(x, kind, snr, -3.0, SR, np.random.default_rng(1))
            noise = y - x
            measured = 20 * np.log10(active_level(x, SR) / np.sqrt(np.mean(noise ** 2)))
            assert abs(measured - snr) < 0.2, (kind, snr, measured)
            assert abs(rms - np.sqrt(np.mean(noise ** 2))) < 1e-9


def test_babble_is_modulated_like_syllables() -> None:
    from nsa.corpus.channel import babble

    b = babble(SR * 4, SR, np.random.default_rng(2), talkers=1)
    env = np.sqrt(np.mean(b[: SR * 4 // 480 * 480].reshape(-1, 480) ** 2, axis=1))  # 100 Hz
    spec = np.abs(np.fft.rfft(env - env.mean()))
    f = np.fft.rfftfreq(len(env), 0.01)
    assert 2.5 <= f[np.argmax(spec)] <= 6.5


def test_room_impulse_response_decays_at_its_rt60() -> None:
    """Schroeder backward integration of the IR: the -5 to -25 dB slope gives the RT60."""
    for rt60 in (0.1, 0.4, 0.8):
        h = room_ir(rt60, -5.0, SR, np.random.default_rng(3))
        tail = h.copy()
        tail[0] = 0.0
        edc = 10 * np.log10(np.cumsum(tail[::-1] ** 2)[::-1] / np.sum(tail ** 2))
        i5, i25 = np.argmax(edc < -5), np.argmax(edc < -25)
        est = 3 * (i25 - i5) / SR
        assert abs(est - rt60) < 0.2 * rt60, (rt60, est)
        assert h[0] == 1.0  # direct path at lag 0: reverberation does not move onsets


def test_low_sample_rate_removes_the_top_of_the_band(rng: np.random.Generator) -> None:
    x = rng.standard_normal(SR) * 0.1
    y = apply_channel(x, SR, Channel(sample_rate=8000), rng)
    spec = np.abs(np.fft.rfft(y)) ** 2
    f = np.fft.rfftfreq(len(y), 1 / SR)
    assert spec[f > 4500].sum() < 1e-4 * spec[f < 3800].sum()
    assert len(y) == len(x) and y.dtype == np.float32


def test_gate_makes_digital_silence_and_clipping_clips(rng: np.random.Generator) -> None:
    x = _voice(rng) + rng.normal(0, 1e-3, 2 * SR)
    g = noise_gate(x, 3e-3, SR)
    assert np.mean(g[: int(0.25 * SR)] == 0) > 0.9  # the lead-in is gated to exact zeros
    assert np.allclose(g[int(0.37 * SR): int(0.45 * SR)], x[int(0.37 * SR): int(0.45 * SR)])  # voiced
    y = apply_channel(x, SR, Channel(peak_dbfs=-6.0, clip_over_db=4.0), rng)
    assert np.mean(np.abs(y) >= 0.999) > 0.001 and np.abs(y).max() <= 1.0
    y = apply_channel(x, SR, Channel(peak_dbfs=-12.0), rng)
    assert abs(20 * np.log10(np.abs(y).max()) + 12.0) < 0.1


def test_a_seeded_chain_is_repeatable(rng: np.random.Generator) -> None:
    x = _voice(rng)
    ch = draw_channel(np.random.default_rng(5))
    a = apply_channel(x, SR, ch, np.random.default_rng(6))
    b = apply_channel(x, SR, ch, np.random.default_rng(6))
    np.testing.assert_array_equal(a, b)
    assert np.isfinite(a).all() and np.abs(a).max() <= 1.0


def test_make_corpus_channel_changes_audio_only(tmp_path) -> None:
    world = make_corpus(tmp_path / "world", performers=1, takes=1, seed=2, actions=("laugh", "yawn"))
    clean = make_corpus(tmp_path / "clean", performers=1, takes=1, seed=2, actions=("laugh", "yawn"),
                        channel="none")
    meta_w = json.loads((world / "corpus.json").read_text())
    meta_c = json.loads((clean / "corpus.json").read_text())
    assert meta_w["params"]["channel"] == "world" and meta_c["params"]["channel"] == "none"
    assert all(t["channel"] is None for t in meta_c["takes"])
    assert any(t["channel"] for t in meta_w["takes"])
    for rw, rc in zip(Dataset.load(world).takes, Dataset.load(clean).takes):
        np.testing.assert_array_equal(read_motion(rw.motion).points, read_motion(rc.motion).points)
        aw, ac = load_audio(rw.audio, SR).samples, load_audio(rc.audio, SR).samples
        assert aw.shape == ac.shape
        info = next(t for t in meta_w["takes"] if t["take_id"] == rw.take_id)
        assert (not np.array_equal(aw, ac)) == bool(info["channel"])


def test_a_take_reads_the_same_through_every_channel_copy(tmp_path) -> None:
    """WAV 48/16/8 kHz of a take give front-end features within a tenth of their spread of the
    pristine take's; OGG Vorbis and MP3 128k (real encoders: ffmpeg's libvorbis and libmp3lame)
    keep the energy and the envelope (c1, c2) that close, not the high cepstra; noise and reverberation move them more but stay finite (bench/bench_channel.py
    measures what that does to the bank's choice and the motion)."""
    from nsa.corpus.channel import RECORDINGS, recordings
    from nsa.corpus.make import TakeSpec, generate_take
    from nsa.features import mfcc

    x = generate_take(TakeSpec(1, "laugh", 9, 0, 60, SR, 0.3, 1.5, "none"))[0]
    files = recordings(x, SR, tmp_path)
    assert set(files) == set(RECORDINGS)
    ref = mfcc(x, SR)
    act = ref[:, 0] * 10 / np.log(10) > 10
    for name, path in files.items():
        y = load_audio(path, SR).samples
        A = mfcc(y, SR)[: len(ref)]
        rel = np.sqrt(np.mean((A[act] - ref[act][: len(A)]) ** 2, axis=0)) / ref[act].std(axis=0)
        print(f"{name}: worst column error {rel.max():.3f} sd")
        assert np.isfinite(A).all()
        if name.startswith("wav"):  # resampling: the band survives whole
            assert rel.max() < 0.1, name
        elif name in ("ogg_vorbis", "mp3_128k"):  # codecs: energy and spectral envelope survive;
            assert rel[:3].max() < 0.15, name     # the high cepstra carry their quantisation noise


def test_the_users_noise_and_room_are_not_the_corpus_channel_models() -> None:
    """The channel-invariance copies (``recordings``) meet conditions we did not train on: pink
    noise from an IIR filter (not the corpus's frequency-domain tilt on default_rng draws), 20 dB
    below the active level, and a shoebox room by image sources (pyroomacoustics), RT60 ~0.5 s,
    its direct path at lag 0 (onsets unmoved), not the exponential-noise tail of ``room_ir``."""
    pra = __import__("pytest").importorskip("pyroomacoustics")
    from scipy.signal import welch

    from nsa.corpus.channel import _user_rng, user_noise, user_room_ir

    h = user_room_ir(SR)
    assert h[0] == 1.0 and np.abs(h).argmax() == 0
    rt60 = pra.experimental.measure_rt60(h, fs=SR)
    late = np.sum(h[int(0.0025 * SR):] ** 2)
    drr = 10 * np.log10(np.sum(h[:int(0.0025 * SR)] ** 2) / late)
    print(f"user room: RT60 {rt60:.3f} s, DRR {drr:.1f} dB")
    assert 0.4 <= rt60 <= 0.6 and 0.0 < drr < 8.0
    # image sources: the early part is discrete reflections (peaky: excess kurtosis in the
    # tens); the corpus's room is Gaussian noise from its first reflection on (about 0)
    from scipy.stats import kurtosis

    early = slice(int(0.003 * SR), int(0.02 * SR))
    ours = room_ir(0.5, 3.0, SR, np.random.default_rng(0))
    assert kurtosis(h[early]) > 10.0 > 2.0 > kurtosis(ours[early])

    x = np.zeros(4 * SR)
    x[SR:3 * SR] = 0.3 * np.sin(2 * np.pi * 220 * np.arange(2 * SR) / SR)
    noise = user_noise(x, 20.0, SR, _user_rng(0)) - x
    assert abs(20 * np.log10(active_level(x, SR) / np.sqrt(np.mean(noise ** 2))) - 20.0) < 0.01
    f, p = welch(noise, SR, nperseg=8192)
    band = (f >= 200) & (f <= 3200)
    slope = np.polyfit(np.log2(f[band]), 10 * np.log10(p[band]), 1)[0]
    print(f"user noise: {slope:.2f} dB/octave")
    assert -3.5 < slope < -2.5  # pink; the corpus's stationary noise is drawn in 0..-6 (white: 0)
