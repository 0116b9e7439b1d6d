"""Audio files whose names are not plain ASCII (docs/results/integrator_walkthrough.md): a
folder with spaces and umlauts, and a name that is not UTF-8 at all (Latin-1 bytes, as an old
Windows share or an SD card written elsewhere gives them; Python hands it over as a str with
surrogate escapes). Before: soundfile encoded the str strictly and such a clip could not be
read ("surrogates not allowed") or written."""

from __future__ import annotations

import os

import numpy as np
import pytest

from nsa.io.audio import load_audio, save_audio


@pytest.mark.parametrize("name", [b"my clips/l\xc3\xa4cheln \xc3\xbc.wav", b"l\xe4tin1 take.wav", b"l\xe4tin1.flac"])
def test_a_clip_whose_name_is_any_bytes_the_os_allows_is_written_and_read(tmp_path, rng, name):
    path = tmp_path / os.fsdecode(name)
    path.parent.mkdir(parents=True, exist_ok=True)
    x = (0.3 * rng.standard_normal(4800)).astype(np.float32).clip(-1, 1)
    save_audio(path, x, 16000)
    assert os.fsencode(path.name) in os.listdir(os.fsencode(path.parent))   # the very bytes
    a = load_audio(path, sr=None)
    assert a.sr == a.source_sr == 16000 and len(a.samples) == len(x)
    assert np.max(np.abs(a.samples - x)) < 1e-4   # 16-bit PCM
