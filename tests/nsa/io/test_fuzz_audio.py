"""Fuzzing nsa.io.audio.load_audio (WAV, FLAC, OGG): mutated files and random bytes give a
documented error or a clip, never a traceback, a hang or a crash. bench/bench_fuzz.py runs
2000 cases per format; here 50."""

from __future__ import annotations

import pytest

CASES = 50


@pytest.mark.parametrize("fmt", ["wav", "flac", "ogg"])
def test_audio_loader_survives_fuzzing(fuzz, assert_clean, fmt, seed) -> None:
    # FLAC frames and Ogg pages carry CRCs: a damaged one is refused, never half-read (about 1 %
    # of mutations still load, too few to expect in 50 cases; the bench's 2000 show them).
    assert_clean(fuzz.fuzz(fmt, CASES, seed=seed), reaches_parser=fmt == "wav")


def test_a_lying_header_is_refused_without_allocating_it(tmp_path) -> None:
    """A FLAC whose STREAMINFO claims 1.7e9 frames (found by the fuzzer: 6.5 GiB asked for)."""
    import numpy as np

    from nsa.errors import InputError
    from nsa.io.audio import load_audio, save_audio

    path = save_audio(tmp_path / "c.flac", np.zeros(4000, np.float32) + 0.1, 16000)
    b = bytearray(path.read_bytes())
    # STREAMINFO: total samples are the low 36 bits of bytes 21..25 (after "fLaC" and the block header)
    b[21] |= 0x0F
    b[22:26] = b"\xff\xff\xff\xff"
    path.write_bytes(bytes(b))
    import tracemalloc

    tracemalloc.start()
    try:
        with pytest.raises(InputError, match="c.flac: (cannot read audio|truncated or damaged)"):
            load_audio(path, sr=None)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50e6, f"{peak / 1e6:.0f} MB allocated"  # numpy reports to tracemalloc


def test_a_damaged_sample_rate_is_refused(tmp_path) -> None:
    import struct

    import numpy as np

    from nsa.errors import InputError
    from nsa.io.audio import load_audio, save_audio

    path = save_audio(tmp_path / "c.wav", np.zeros(800, np.float32), 16000)
    b = bytearray(path.read_bytes())
    b[24:28] = struct.pack("<I", 3)  # fmt chunk: sample rate
    path.write_bytes(bytes(b))
    with pytest.raises(InputError, match="sample rate 3 Hz is outside"):
        load_audio(path)
