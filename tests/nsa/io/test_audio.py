"""Audio import: formats, rates, channels, clipping, and bad files."""

from __future__ import annotations

import logging
from pathlib import Path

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


def _ffmpeg(*args: str, cwd: Path | None = None) -> None:
    import subprocess

    import imageio_ffmpeg  # a dependency of nsa (video, codecs), with its own ffmpeg binary

    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-nostdin", "-loglevel", "error", "-y", *args], check=True,
                   timeout=60, cwd=cwd)


@pytest.mark.parametrize("name, codec, channels", [("Voice Memo 3.m4a", "aac", 1), ("take:2.m4a", "aac", 2),
                                                  ("clip.3gp", "aac", 1), ("clip.aac", "aac", 1),
                                                  ("clip.webm", "libopus", 1), ("video.mp4", "aac", 2)])
def test_a_phone_recording_reads_as_recorded(tmp_path, name: str, codec: str, channels: int) -> None:
    """What a phone records (AAC in .m4a/.3gp/.mp4, raw AAC, Opus in WebM) reads through ffmpeg at its own
    rate and channel count, with its pitch and length; a ':' in the name is no ffmpeg protocol."""
    clip = tmp_path / name
    extra = ["-f", "lavfi", "-i", "testsrc=size=64x64:rate=10:duration=1", "-map", "0:a", "-map", "1:v",
             "-c:v", "mpeg4"] if name.startswith("video") else []
    _ffmpeg("-f", "lavfi", "-i", "sine=frequency=440:duration=1", *extra, "-ac", str(channels),
            "-ar", "48000" if codec == "libopus" else "44100", "-c:a", codec, f"file:{clip}")
    a = load_audio(clip, 16000)
    assert a.source_sr == (48000 if codec == "libopus" else 44100) and a.source_channels == channels
    # raw ADTS AAC has no edit list: the encoder's priming and last-frame padding stay (<= 2048 samples)
    assert a.duration == pytest.approx(1.0, abs=0.05 if name.endswith(".aac") else 0.005)
    spec = np.abs(np.fft.rfft(a.samples[1600:-1600]))
    assert np.argmax(spec) * 16000 / (a.samples.size - 3200) == pytest.approx(440, abs=3)


def test_a_cut_or_soundless_phone_recording_is_refused_not_read_shorter(tmp_path) -> None:
    """ffmpeg decodes a cut MP4 up to the cut and exits 0 ("partial file"): refused in one line, as a
    truncated WAV is; so are a file with no sound stream and one that is no MP4 at all."""
    whole = tmp_path / "whole.m4a"
    _ffmpeg("-f", "lavfi", "-i", "sine=frequency=440:duration=10", "-c:a", "aac", "-movflags", "+faststart",
            str(whole))
    assert load_audio(whole).duration == pytest.approx(10.0, abs=0.03)
    data = whole.read_bytes()
    cut = tmp_path / "cut.m4a"
    cut.write_bytes(data[: len(data) * 2 // 3])
    silent_video = tmp_path / "silent.mp4"
    _ffmpeg("-f", "lavfi", "-i", "testsrc=size=64x64:rate=10:duration=1", "-c:v", "mpeg4", str(silent_video))
    text = tmp_path / "notes.m4a"
    text.write_text("hello")
    for bad, why in ((cut, "partial file"), (silent_video, "no audio stream"), (text, "moov atom not found")):
        with pytest.raises(InputError) as e:
            load_audio(bad)
        msg = str(e.value)
        print(msg)
        assert len(msg.splitlines()) == 1 and str(bad) in msg and "cannot decode" in msg and why in msg


def test_a_format_nsa_cannot_read_says_how_to_convert_it(tmp_path) -> None:
    """Outside libsndfile's formats and the phone formats: one line naming the formats that do read and
    the command that converts this file; the converted file then reads."""
    clip = tmp_path / "Voice Memo 3.caf"
    _ffmpeg("-f", "lavfi", "-i", "sine=frequency=440:duration=1", "-c:a", "alac", str(clip))  # Apple Lossless
    with pytest.raises(InputError) as e:
        load_audio(clip)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and str(clip) in msg
    assert "WAV, FLAC, OGG (Vorbis or Opus), MP3, AIFF or M4A/MP4/AAC/3GP/AMR/WEBM" in msg
    assert "ffmpeg -i 'Voice Memo 3.caf' 'Voice Memo 3.wav'" in msg
    _ffmpeg("-i", clip.name, "Voice Memo 3.wav", cwd=tmp_path)  # the command as said, in the clip's folder
    assert load_audio(tmp_path / "Voice Memo 3.wav").duration == pytest.approx(1.0, abs=0.05)


def test_folders_of_clips_take_phone_recordings(tmp_path) -> None:
    """`nsa adapt`/`nsa detect train`/`nsa enroll --from` pick clips by suffix: a phone's .m4a among them."""
    from nsa.hmm.adapt import adaptation_clips

    (tmp_path / "laugh").mkdir()
    _ffmpeg("-f", "lavfi", "-i", "sine=frequency=440:duration=1", "-c:a", "aac", str(tmp_path / "laugh" / "a.m4a"))
    sf.write(tmp_path / "laugh" / "b.wav", _tone(16000, 0.5), 16000)
    assert [p.name for p, _ in adaptation_clips(tmp_path)] == ["a.m4a", "b.wav"]


def test_folders_of_clips_take_aiff_and_opus_voice_notes(tmp_path, caplog) -> None:
    """A Mac's AIFF and a messenger's .opus voice note are libsndfile's formats, but no folder command
    picked them up: they were left out of `nsa adapt`'s count without a word."""
    from nsa.hmm.adapt import adaptation_clips

    (tmp_path / "laugh").mkdir()
    x = _tone(48000, 0.5)
    sf.write(tmp_path / "laugh" / "a.aiff", x, 48000, subtype="PCM_24")
    sf.write(tmp_path / "laugh" / "b.AIF", x, 48000, format="AIFF", subtype="PCM_16")
    sf.write(tmp_path / "laugh" / "c.opus", x, 48000, format="OGG", subtype="OPUS")
    with caplog.at_level(logging.WARNING):
        found = [p.name for p, _ in adaptation_clips(tmp_path)]
    assert found == ["a.aiff", "b.AIF", "c.opus"] and not caplog.records, caplog.records
    for name in found:
        a = load_audio(tmp_path / "laugh" / name, 16000)
        assert a.source_sr == 48000 and a.duration == pytest.approx(0.5, abs=0.01), name
        spec = np.abs(np.fft.rfft(a.samples[1600:-1600]))
        assert np.argmax(spec) * 16000 / (a.samples.size - 3200) == pytest.approx(440, abs=5), name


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


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_float_file_with_non_finite_samples_is_refused_naming_it(tmp_path, bad) -> None:
    """A float WAV written from broken data read as is: `nsa adapt` then failed on "A: audio features
    contain NaN or infinite values" (no file named) and `nsa replay` rested the face without a word."""
    from types import SimpleNamespace

    from nsa.hmm.adapt import adapt_bank

    x = _tone(48000, 2.0, amp=0.3)
    x[70_000] = bad   # in the second block read (BLOCK_FRAMES = 65536), at 1.458 s
    (tmp_path / "laugh").mkdir()
    clip = tmp_path / "laugh" / "take 1.wav"
    sf.write(clip, np.stack([x, _tone(48000, 2.0, 300, 0.3)], 1), 48000, subtype="FLOAT")
    with pytest.raises(InputError) as e:
        load_audio(clip)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and str(clip) in msg and "NaN or infinite" in msg and "1.458 s" in msg, msg
    with pytest.raises(InputError, match="take 1.wav: samples: NaN or infinite"):
        adapt_bank(SimpleNamespace(sr=16000), tmp_path)   # refused on reading, before the bank scores it
