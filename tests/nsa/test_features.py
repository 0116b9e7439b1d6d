"""MFCC: one vector per motion frame, equal to python_speech_features, streaming == batch."""

from __future__ import annotations

import numpy as np
import pytest
import python_speech_features as psf
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.errors import InputError
from nsa.features import MfccConfig, StreamingMfcc, frame_count, mfcc, samples_for_frames


def test_matches_python_speech_features_reference(rng: np.random.Generator) -> None:
    sr, fps = 48000, 60
    x = rng.normal(0, 0.1, sr)
    ours = mfcc(x, sr, fps, window="rect")
    ref = psf.mfcc(x, sr, winlen=800 / sr, winstep=800 / sr, numcep=13, nfilt=26, nfft=1024,
                   preemph=0.97, ceplifter=22, appendEnergy=True)
    assert ours.shape == (60, 13)
    np.testing.assert_allclose(ours, ref[:60], rtol=1e-10, atol=1e-10)


def test_layout_at_48k_60fps() -> None:
    assert samples_for_frames(1, 48000, 60) == 800
    assert frame_count(48000 * 3, 48000, 60) == 180
    assert frame_count(48000 * 3 - 1, 48000, 60) == 179
    # fractional hops (44.1 kHz / 60 fps = 735, 16 kHz / 60 = 266.67) still give one row a frame
    assert mfcc(np.zeros(16000), 16000, 60).shape == (60, 13)
    assert mfcc(np.zeros(44100), 44100, 60).shape == (60, 13)


def test_n_frames_pads_and_truncates(rng: np.random.Generator) -> None:
    x = rng.normal(0, 0.1, 8000)
    base = mfcc(x, 48000, 60)
    assert base.shape[0] == 10
    np.testing.assert_allclose(mfcc(x, 48000, 60, n_frames=7), base[:7], rtol=1e-12, atol=1e-12)
    longer = mfcc(x, 48000, 60, n_frames=12)
    np.testing.assert_allclose(longer[:10], base, rtol=1e-12, atol=1e-12)
    assert np.isfinite(longer).all()


@settings(derandomize=True, max_examples=40, deadline=None)
@given(blocks=st.lists(st.integers(1, 4000), min_size=1, max_size=30),
       win_s=st.sampled_from([None, 0.025, 0.04]), sr=st.sampled_from([48000, 16000, 44100]))
def test_streaming_equals_batch(blocks: list[int], win_s: float | None, sr: int) -> None:
    rng = np.random.default_rng(sum(blocks) + sr)
    x = rng.normal(0, 0.1, sum(blocks))
    batch = mfcc(x, sr, 60, win_s=win_s)
    s = StreamingMfcc(sr, 60, win_s=win_s)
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
    assert out[:, 0].max() == pytest.approx(np.log(1e-10))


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
