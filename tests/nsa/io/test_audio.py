"""Audio import: formats, rates, channels, clipping, and bad files."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import soundfile as sf

from nsa.errors import InputError
from nsa.io.audio import load_audio, resample, save_audio


def _tone(sr: int, seconds: float, f: float = 440.0, amp: float = 0.5) -> np.ndarray:
    t = np.arange(int(sr * seconds)) / sr
    return (amp * np.sin(2 * np.pi * f * t)).astype(np.float32)


@pytest.mark.parametrize("ext,subtype", [(".wav", "PCM_16"), (".flac", "PCM_24"), (".ogg", "VORBIS"),
                                        (".mp3", "MPEG_LAYER_III")])
def test_formats_and_resampling(tmp_path, ext: str, subtype: str) -> None:
    x = _tone(16000, 1.0)
    path = tmp_path / f"tone{ext}"
    sf.write(path, x, 16000, subtype=subtype)
    a = load_audio(path, 48000)
    assert a.sr == 48000 and a.source_sr == 16000
    assert a.samples.dtype == np.float32 and a.samples.ndim == 1
    assert abs(a.samples.size - 48000) <= 2
    assert a.duration == pytest.approx(1.0, abs=1e-3)
    spec = np.abs(np.fft.rfft(a.samples[4800:-4800]))
    peak_hz = np.argmax(spec) * 48000 / (a.samples.size - 9600)
    assert peak_hz == pytest.approx(440, abs=2)  # the pitch survives resampling
    assert a.clipped_fraction == 0.0


def test_stereo_is_mixed_down(tmp_path) -> None:
    left, right = _tone(48000, 0.5, 300), _tone(48000, 0.5, 500)
    sf.write(tmp_path / "st.wav", np.stack([left, right], 1), 48000, subtype="FLOAT")
    a = load_audio(tmp_path / "st.wav")
    assert a.source_channels == 2
    np.testing.assert_allclose(a.samples, (left + right) / 2, atol=1e-6)


def test_clipping_is_reported(tmp_path, caplog) -> None:
    x = np.clip(_tone(48000, 0.5, amp=1.6), -1, 1)
    save_audio(tmp_path / "hot.wav", x, 48000)
    with caplog.at_level(logging.WARNING):
        a = load_audio(tmp_path / "hot.wav")
    assert a.clipped_fraction > 0.2
    assert "clipped" in caplog.text


def test_keep_native_rate(tmp_path) -> None:
    save_audio(tmp_path / "a.wav", _tone(22050, 0.2), 22050)
    assert load_audio(tmp_path / "a.wav", sr=None).sr == 22050


def test_resample_integer_ratio_keeps_length() -> None:
    assert resample(np.zeros(44100), 44100, 48000).size == 48000


def test_truncated_wav_is_one_line_error(tmp_path) -> None:
    path = tmp_path / "cut.wav"
    save_audio(path, _tone(48000, 1.0), 48000)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as e:
        load_audio(path)
    msg = str(e.value)
    assert "cut.wav" in msg and "truncated" in msg and "\n" not in msg


def test_a_phone_clip_nsa_cannot_read_says_how_to_convert_it(tmp_path) -> None:
    """A phone's voice memo is AAC in an .m4a (libsndfile reads no AAC): one line naming the file, the
    formats that do work (MP3 and Opus included) and the command that converts it; the converted
    file then reads."""
    import subprocess

    import imageio_ffmpeg  # a dependency of nsa (video), with its own ffmpeg binary

    ffmpeg = imageio_ffmpeg.get_ffmpeg_exe()
    clip = tmp_path / "Voice Memo 3.m4a"
    subprocess.run([ffmpeg, "-loglevel", "error", "-f", "lavfi", "-i", "sine=frequency=440:duration=1",
                    "-ar", "44100", "-c:a", "aac", str(clip)], check=True, timeout=60)
    with pytest.raises(InputError) as e:
        load_audio(clip)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and str(clip) in msg
    assert "WAV, FLAC, OGG (Vorbis or Opus) or MP3" in msg
    command = "ffmpeg -i 'Voice Memo 3.m4a' 'Voice Memo 3.wav'"
    assert command in msg
    subprocess.run([ffmpeg, "-loglevel", "error", "-i", clip.name, "Voice Memo 3.wav"], check=True, timeout=60,
                   cwd=tmp_path)  # the command as said, in the clip's folder
    assert load_audio(tmp_path / "Voice Memo 3.wav").duration == pytest.approx(1.0, abs=0.05)


def test_not_audio_and_missing(tmp_path) -> None:
    (tmp_path / "x.wav").write_text("hello")
    with pytest.raises(InputError, match="x.wav"):
        load_audio(tmp_path / "x.wav")
    with pytest.raises(InputError, match="not found"):
        load_audio(tmp_path / "nope.wav")
    (tmp_path / "clips").mkdir()  # a folder given where a clip was expected: say so, not "not found"
    with pytest.raises(InputError, match="clips: is a folder; expected an audio file"):
        load_audio(tmp_path / "clips")
    sf.write(tmp_path / "empty.wav", np.zeros(0, np.float32), 48000)
    with pytest.raises(InputError, match="no samples"):
        load_audio(tmp_path / "empty.wav")
