"""The audio front end: one vector per motion frame, cepstra equal to python_speech_features,
energy in dBFS relative to a tracked floor, streaming == batch, running CMVN -> offline CMVN,
channel invariance (rate, gain, codec-like low-pass), the front-end version check."""

from __future__ import annotations

import numpy as np
import pytest
import python_speech_features as psf
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.errors import InputError, ModelFileError
from nsa.features import (FRONT_END_VERSION, MfccConfig, RunningCmvn, StreamingMfcc, check_front_end,
                          cmvn_stats, frame_count, front_end_record, mfcc, samples_for_frames)
from nsa.io.audio import resample

_DB = 10 / np.log(10)


def test_cepstra_match_python_speech_features_reference(rng: np.random.Generator) -> None:
    sr, fps = 48000, 60
    x = rng.normal(0, 0.1, sr)
    ours = mfcc(x, sr, fps, window="rect", nfilt=26, nfft=1024, lowfreq=0, highfreq=None,
                cmvn="none", energy="absolute")
    ref = psf.mfcc(x, sr, winlen=800 / sr, winstep=800 / sr, numcep=13, nfilt=26, nfft=1024,
                   preemph=0.97, ceplifter=22, appendEnergy=True)
    assert ours.shape == (60, 13)
    np.testing.assert_allclose(ours[:, 1:], ref[:60, 1:], rtol=1e-10, atol=1e-10)


def test_energy_is_band_power_in_dbfs() -> None:
    """A full-scale 1 kHz sine has mean power 0.5 (-3 dBFS); a 6 kHz one lies outside the band."""
    t = np.arange(48000) / 48000
    for f in (300, 1000, 3000):  # pre-emphasis does not tilt the energy
        e_in = mfcc(np.sin(2 * np.pi * f * t), 48000, energy="absolute")[5:-5, 0] * _DB
        np.testing.assert_allclose(e_in, -3.01, atol=0.2)
    e_out = mfcc(np.sin(2 * np.pi * 6000 * t), 48000, energy="absolute")[5:-5, 0] * _DB
    assert e_out.max() < -30  # window sidelobes only


def test_layout_at_48k_60fps() -> None:
    assert samples_for_frames(1, 48000, 60) == 800
    assert frame_count(48000 * 3, 48000, 60) == 180
    assert frame_count(48000 * 3 - 1, 48000, 60) == 179
    # fractional hops (44.1 kHz / 60 fps = 735, 16 kHz / 60 = 266.67) still give one row a frame
    assert mfcc(np.zeros(16000), 16000, 60).shape == (60, 13)
    assert mfcc(np.zeros(44100), 44100, 60).shape == (60, 13)


def test_n_frames_pads_and_truncates(rng: np.random.Generator) -> None:
    x = rng.normal(0, 0.1, 8000)
    base = mfcc(x, 48000, 60, raw=True)  # raw: CMVN's statistics depend on the frames given
    assert base.shape[0] == 10
    np.testing.assert_allclose(mfcc(x, 48000, 60, n_frames=7, raw=True), base[:7], rtol=1e-12, atol=1e-12)
    longer = mfcc(x, 48000, 60, n_frames=12, raw=True)
    np.testing.assert_allclose(longer[:10], base, rtol=1e-12, atol=1e-12)
    assert np.isfinite(longer).all()


@settings(derandomize=True, max_examples=40, deadline=None)
@given(blocks=st.lists(st.integers(1, 4000), min_size=1, max_size=30),
       win_s=st.sampled_from([None, 0.025, 0.04]), sr=st.sampled_from([48000, 16000, 44100]),
       level_floor_db=st.sampled_from([0.0, 20.0]))
def test_streaming_equals_batch(blocks: list[int], win_s: float | None, sr: int, level_floor_db: float) -> None:
    rng = np.random.default_rng(sum(blocks) + sr)
    x = rng.normal(0, 0.1, sum(blocks))
    x[: len(x) // 3] *= 0.01  # a quiet start then louder: the floor and level trackers have work to do
    opts = dict(win_s=win_s, level_floor_db=level_floor_db, level_window_s=0.2)
    batch = mfcc(x, sr, 60, raw=True, **opts)
    s = StreamingMfcc(sr, 60, normalise=False, **opts)
    parts, i = [], 0
    for n in blocks:
        out = s.push(x[i:i + n])
        assert out.shape[1] == 13
        parts.append(out)
        i += n
    parts.append(s.flush())
    stream = np.concatenate(parts)
    assert stream.shape == batch.shape
    np.testing.assert_allclose(stream, batch, rtol=1e-9, atol=1e-9)
    assert s.frames_out == batch.shape[0]


def test_streaming_latency_is_one_hop_with_default_window() -> None:
    s = StreamingMfcc(48000, 60)
    assert s.push(np.zeros(799)).shape[0] == 0
    assert s.push(np.zeros(1)).shape[0] == 1


def test_frame_count_matches_motion_for_every_take(small_takes) -> None:
    for tk in small_takes:
        assert frame_count(tk.audio.size, tk.sr, tk.fps) == tk.n_frames, tk.take_id
        assert mfcc(tk.audio, tk.sr, tk.fps).shape == (tk.n_frames, 13), tk.take_id


def test_silence_is_finite() -> None:
    out = mfcc(np.zeros(4800), 48000, 60)
    assert np.isfinite(out).all()
    assert out[:, 0].max() == 0.0  # at the floor
    absolute = mfcc(np.zeros(4800), 48000, 60, energy="absolute")
    assert absolute[:, 0].max() == pytest.approx(np.log(1e-10))


def test_digital_silence_then_noise_floor_stays_at_the_floor(rng: np.random.Generator) -> None:
    """Digital silence then a -70 dBFS noise floor: the energy column never rises above the
    minimum floor by more than a few dB (the event detector's onset needs 8)."""
    x = np.concatenate([np.zeros(48000 * 2), rng.normal(0, 10 ** (-70 / 20), 48000 * 3)])
    s = StreamingMfcc(48000, 60)
    e = np.concatenate([s.push(x[i:i + 480]) for i in range(0, len(x), 480)])[:, 0] * _DB
    assert e.max() < 3.0, e.max()


def test_energy_follows_the_floor_not_the_gain(rng: np.random.Generator) -> None:
    """With a noise floor above the minimum, a 20 dB gain change moves nothing."""
    t = np.arange(48000 * 2) / 48000
    tone = np.sin(2 * np.pi * 300 * t) * (np.sin(2 * np.pi * 2 * t) > 0) * 0.3
    x = tone + rng.normal(0, 0.03, t.size)
    a, b = mfcc(x, 48000), mfcc(x * 0.1, 48000)
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_level_floor_hides_what_lies_far_below_the_voice(rng: np.random.Generator) -> None:
    """``level_floor_db``: a voice alone and with pink-ish noise 30 dB below it give nearly the same
    cepstra on its loud frames (the raw log bands read the noise in the spectral valleys);
    gain-independent; digital silence and a clip with no quiet part are untouched."""
    from scipy.signal import lfilter

    x = _take("laugh")
    noise = lfilter([1.0], [1.0, -0.9], rng.standard_normal(x.size))
    noise *= np.sqrt(np.mean(x[np.abs(x) > 0.1 * np.abs(x).max()] ** 2) / np.mean(noise ** 2)) * 10 ** (-30 / 20)
    on = dict(level_floor_db=20.0)
    ref = mfcc(x, 48000, raw=True)
    loud = ref[:, 0] * _DB > 25
    err = {}
    for name, kw in (("log bands", {}), ("level floor", on)):
        a, b = mfcc(x, 48000, raw=True, **kw), mfcc(x + noise, 48000, raw=True, **kw)
        err[name] = float(np.sqrt(np.mean((a[loud, 1:] - b[loud, 1:]) ** 2)))
    print("c1-c12 RMS change with noise 30 dB down:", err)
    assert err["level floor"] < 0.5 * err["log bands"]
    # the cepstra (the energy column meets the -70 dBFS minimum floor at this gain)
    np.testing.assert_allclose(mfcc(x + noise, 48000, **on)[:, 1:], mfcc(0.1 * (x + noise), 48000, **on)[:, 1:],
                               atol=1e-9)
    np.testing.assert_array_equal(mfcc(np.zeros(4800), 48000, **on), mfcc(np.zeros(4800), 48000))
    tone = 0.3 * np.sin(2 * np.pi * 440 * np.arange(4800) / 48000) + 0.1 * rng.standard_normal(4800)
    np.testing.assert_array_equal(mfcc(tone, 48000, level_floor_db=60.0), mfcc(tone, 48000))


def test_front_end_record_omits_later_options_left_off() -> None:
    """A file made before ``level_floor_db`` existed and one made now with it off carry the same
    record (the caches keyed by it stay valid); one made with it on records it and reads back."""
    assert "level_floor_db" not in front_end_record(MfccConfig())
    rec = front_end_record(MfccConfig(level_floor_db=20.0))
    assert rec["level_floor_db"] == 20.0 and check_front_end(rec).level_floor_db == 20.0
    with pytest.raises(InputError, match="level_floor_db"):
        MfccConfig.from_mapping({"level_floor_db": -3.0})


def _take(action: str = "laugh"):
    from nsa.corpus.make import TakeSpec, generate_take

    return generate_take(TakeSpec(0, action, 1, 0, 60, 48000, 0.3, 1.5, "none"))[0]


@pytest.mark.parametrize("rate", [16000, 8000])
def test_band_limit_makes_low_rates_full_citizens(rate: int) -> None:
    """A take through 16 or 8 kHz audio gives the same features as at 48 kHz (to a small
    fraction of the features' spread), because the band stops below every Nyquist rate."""
    a = _take().astype(np.float64)
    b = resample(resample(a, 48000, rate), rate, 48000)[: a.size]
    A, B = mfcc(a, 48000), mfcc(b, 48000)
    act = A[:, 0] * _DB > 10
    rel = np.sqrt(np.mean((A[act] - B[act]) ** 2, axis=0)) / A[act].std(axis=0)
    print(f"{rate} Hz: relative feature error per column {np.round(rel, 3)}")
    assert rel.max() < 0.1
    # the old full-band front end does not have this property
    full = dict(highfreq=None, lowfreq=0.0, cmvn="none")
    Af, Bf = mfcc(a, 48000, **full), mfcc(b, 48000, **full)
    assert np.sqrt(np.mean((Af[act] - Bf[act]) ** 2, axis=0)).max() > 10 * np.sqrt(
        np.mean((A[act] - B[act]) ** 2, axis=0)).max()


def test_cmvn_removes_a_fixed_channel() -> None:
    """A fixed microphone tilt adds a constant to the low cepstra; CMVN takes most of it off.
    (Not all: the tilt also moves frames across the activity threshold.)"""
    from scipy.signal import lfilter

    rng = np.random.default_rng(0)
    a = _take("cry").astype(np.float64)
    a += rng.normal(0, 10 ** (-45 / 20), a.size)  # a room's noise floor
    b = lfilter([1.0, -0.6], [1.0], a)  # a tilted microphone
    A, B = mfcc(a, 48000, cmvn="event"), mfcc(b, 48000, cmvn="event")
    Ar, Br = mfcc(a, 48000, raw=True), mfcc(b, 48000, raw=True)
    act = Ar[:, 0] * _DB > 10
    raw_err = (np.abs(Ar[act, 1:4] - Br[act, 1:4]).mean(0) / Ar[act, 1:4].std(0)).mean()
    cmvn_err = (np.abs(A[act, 1:4] - B[act, 1:4]).mean(0) / A[act, 1:4].std(0)).mean()
    print(f"tilted microphone: c1-c3 change {raw_err:.3f} sd raw, {cmvn_err:.3f} sd after CMVN")
    assert cmvn_err < 0.6 * raw_err


def test_running_cmvn_converges_to_the_offline_one() -> None:
    a = _take("yawn").astype(np.float64)
    cfg = MfccConfig(cmvn="event")
    raw = mfcc(a, 48000, raw=True)
    mean, std = cmvn_stats(raw, cfg)
    exact = RunningCmvn(cfg, prior_frames=0)
    exact.push(raw)
    np.testing.assert_allclose(exact.stats()[0], mean, atol=1e-9)
    np.testing.assert_allclose(exact.stats()[1], std, atol=1e-9)
    # with a prior (a previous event's statistics) the error shrinks as the event goes on
    r = RunningCmvn(cfg, prior=(mean + 3.0, std * 2), prior_frames=10)
    errs = []
    for i in range(len(raw)):
        r.push(raw[i:i + 1])
        errs.append(np.abs(r.stats()[0] - mean).max())
    print(f"running-mean error: max {max(errs):.2f}, final {errs[-1]:.3f}")
    assert errs[-1] < 0.05 * max(errs) and errs[-1] < 0.1 * std.min()
    # the streaming front end normalises with that estimate: its last frame equals offline's
    s = StreamingMfcc(48000, 60, cmvn="event")
    s.cmvn.prior_frames = 0
    stream = np.concatenate([s.push(a[i:i + 4000]) for i in range(0, len(a), 4000)] + [s.flush()])
    np.testing.assert_allclose(stream[-1], mfcc(a, 48000, cmvn="event")[-1], atol=1e-9)


def test_front_end_is_recorded_and_checked() -> None:
    rec = front_end_record(MfccConfig())
    assert rec["front_end"] == FRONT_END_VERSION and check_front_end(rec) == MfccConfig()
    old = {k: v for k, v in rec.items() if k != "front_end"}  # a file from before front end 2
    with pytest.raises(ModelFileError, match="front end 1.*retrain"):
        check_front_end(old, path="bank/P01_laugh.npz")


def test_bad_input() -> None:
    with pytest.raises(InputError, match="mono"):
        mfcc(np.zeros((100, 2)), 48000)
    with pytest.raises(InputError, match="nfft"):
        mfcc(np.zeros(4800), 48000, nfft=512)
    with pytest.raises(InputError, match="unknown MFCC option"):
        MfccConfig.from_mapping({"numceps": 13})
    with pytest.raises(InputError, match="unknown MFCC option"):
        mfcc(np.zeros(4800), 48000, config=MfccConfig(), numceps=3)
    assert mfcc(np.zeros(4800), 48000, config=MfccConfig(), numcep=5).shape == (6, 5)
    with pytest.raises(InputError, match="window"):
        mfcc(np.zeros(4800), 48000, window="hann")
    with pytest.raises(InputError, match="mono"):
        StreamingMfcc(48000).push(np.zeros((10, 2)))
    with pytest.raises(InputError, match="Nyquist"):
        mfcc(np.zeros(1600), 8000, highfreq=5000)
    with pytest.raises(InputError, match="too narrow"):
        mfcc(np.zeros(4800), 48000, nfilt=40, nfft=1024)
    with pytest.raises(InputError, match="cmvn"):
        MfccConfig.from_mapping({"cmvn": "global"})
