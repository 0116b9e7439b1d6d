"""A new user's own clips: one shorter than a motion frame (a click, a cut-off file) was a traceback
in `nsa replay` (a reshape in the retarget) and `nsa synth` (ezc3d dividing by 0 frames); now one
line naming the file. A file libsndfile cannot read that is named .wav was told to convert it with
`ffmpeg -i 'x.wav' 'x.wav'` (onto itself)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.cli import main
from nsa.errors import InputError
from nsa.features import frame_count
from nsa.io.audio import load_audio


def _one_line_error(capsys, argv: list[str], *expect: str) -> str:
    capsys.readouterr()
    assert main(argv) == 1
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]
    assert "Traceback" not in err and last.startswith("nsa: error: "), err[-2000:]
    for e in expect:
        assert e in last, last
    return last


def test_a_clip_shorter_than_one_frame_is_one_line_in_replay_and_synth(tiny_bank_dir, tmp_path, capsys) -> None:
    clip = tmp_path / "click.wav"
    sf.write(clip, np.full(80, 0.1), 16000)  # 5 ms: no 60 fps frame
    for argv in (["replay", str(clip), "--backend", "mock", "--fast", "--model", str(tiny_bank_dir),
                  "--no-profile", "--out", str(tmp_path / "o")],
                 ["synth", str(tiny_bank_dir), str(clip), "-o", str(tmp_path / "m.c3d")]):
        _one_line_error(capsys, ["-q", *argv], str(clip), "5.0 ms of audio: shorter than one motion frame (16.7 ms)")
    assert not (tmp_path / "m.c3d").exists()


@settings(max_examples=80, deadline=None)
@given(rate=st.sampled_from([8000, 11025, 16000, 22050, 44100, 48000]), fps=st.sampled_from([30.0, 60.0, 100.0]),
       extra=st.integers(-3, 3))
def test_the_refusal_is_exactly_a_clip_with_no_frame_at_the_models_rate(tmp_path_factory, rate, fps, extra) -> None:
    """Around one frame's length, at any file rate: refused iff resampling to the model's 48 kHz
    leaves no complete frame; a clip with one frame plays."""
    n = max(1, int(rate / fps) + extra)
    clip = tmp_path_factory.mktemp("edge") / "c.wav"
    sf.write(clip, np.full(n, 0.1), rate)
    try:
        a = load_audio(clip, 48000, min_duration_s=1.0 / fps)
    except InputError as e:
        assert str(e).startswith(f"{clip}: ") and "shorter than one motion frame" in str(e)
        assert frame_count(round(n * 48000 / rate), 48000, fps) == 0, (rate, fps, n)
        return
    assert frame_count(len(a.samples), 48000, fps) >= 1, (rate, fps, n, len(a.samples))


@pytest.mark.parametrize("name", ["notes.wav", "notes.WAV", "memo.caf"])
def test_an_unreadable_file_is_told_a_conversion_that_does_not_overwrite_it(tmp_path, name) -> None:
    path = tmp_path / name
    path.write_text("hello, not audio\n")
    with pytest.raises(InputError) as e:
        load_audio(path)
    msg = str(e.value)
    target = msg.rsplit("ffmpeg -i ", 1)[-1]
    src, dst = (p.strip("'") for p in target.split("' '"))
    assert src == name and dst != name and Path(dst).suffix == ".wav", msg
    assert "Error opening" not in msg and msg.count(str(path)) == 1, msg  # the path once, at the start


def test_live_on_a_clip_shorter_than_one_frame_says_so_not_nan(tiny_bank_dir, tmp_path, capsys) -> None:
    clip = tmp_path / "click.wav"
    sf.write(clip, np.full(80, 0.1), 16000)
    capsys.readouterr()
    assert main(["-q", "live", "--input-file", str(clip), "--backend", "mock", "--model", str(tiny_bank_dir),
                 "--no-profile"]) == 0
    out = capsys.readouterr().out
    assert "0 frames" in out and "nan" not in out and "no frame timed" in out, out
