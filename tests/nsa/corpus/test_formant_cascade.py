"""The voice's formant cascade calls scipy's sosfilt kernel directly (``nsa.corpus.voice.formant_cascade``),
for speed only: every take, and so every cached voice-world file, must be the same bytes as with
``sosfilt(..., zi=zi)`` block by block (the code it replaced, kept here as the reference)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.signal import sosfilt

import nsa.corpus.voice as voice
from nsa.corpus.voice import _resonators, formant_cascade, formants


def _blockwise_sosfilt(sos: np.ndarray, excitation: np.ndarray, block: int) -> np.ndarray:
    """The cascade as ``synthesize`` ran it before (public ``sosfilt``, one call per block)."""
    n_samples = len(excitation)
    out = np.empty(n_samples)
    zi = np.zeros((sos.shape[1], 2))
    for b in range(len(sos)):
        sl = slice(b * block, min(n_samples, (b + 1) * block))
        if not excitation[sl].any() and np.abs(zi).max() < 1e-9:
            out[sl] = 0.0
            continue
        out[sl], zi = sosfilt(sos[b], excitation[sl], zi=zi)
    return out


def _case(seed: int, block: int, n_blocks: int, tail: int, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Random resonators and an excitation with silent blocks (at rest and after sound), exact
    zeros of both signs and a last block shorter than ``block``."""
    rng = np.random.default_rng(seed)
    f = formants(rng.uniform(0, 1, n_blocks), rng.uniform(0, 1, n_blocks), rng.uniform(0, 1, n_blocks),
                 rng.uniform(0, 1, n_blocks), float(rng.uniform(10, 20)))
    bw = np.array([70.0, 90.0, 140.0, 220.0, 350.0]) * (1 + float(rng.uniform(0, 1)))
    sos = _resonators(f, np.broadcast_to(bw, f.shape), 48000)
    n = (n_blocks - 1) * block + tail
    x = rng.standard_normal(n) * scale
    x[rng.random(n) < 0.05] = -0.0
    for b in np.flatnonzero(rng.random(n_blocks) < 0.4):
        x[b * block:(b + 1) * block] = 0.0
    return sos, x


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), block=st.sampled_from([160, 320, 480]), n_blocks=st.integers(1, 40),
       tail=st.integers(1, 480), scale=st.sampled_from([1.0, 1e-3, 1e-12]))
def test_the_cascade_is_blockwise_sosfilt_bit_for_bit(seed: int, block: int, n_blocks: int, tail: int,
                                                      scale: float) -> None:
    tail = min(tail, block)
    sos, x = _case(seed, block, n_blocks, tail, scale)
    want = _blockwise_sosfilt(sos, x, block)
    got = formant_cascade(sos, x, block)
    assert got.dtype == want.dtype and got.shape == want.shape
    assert got.tobytes() == want.tobytes()  # exact, signs of zero included
    assert x.tobytes() == _case(seed, block, n_blocks, tail, scale)[1].tobytes()  # the input is not filtered in place


def test_a_small_voice_world_caches_the_same_arrays(tmp_path, monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    """Two speakers' takes of two actions in worlds 4 and 8 (and their speech), built into two fresh
    caches, once through the old block-by-block sosfilt: the cached files hold equal arrays."""
    from nsa.features import MfccConfig
    from nsa.hmm.bank_classifier import SPEECH, cached_world_clips
    from nsa.io.arrayfile import load_arrays

    def build(cache: str) -> list:
        monkeypatch.setenv("NSA_CACHE", str(tmp_path / cache))
        for version in (None, 8):
            cached_world_clips(("laugh", "sneeze"), 48000, 60.0, MfccConfig(), speakers=2, n_jobs=1, seed=seed,
                               version=version)
        cached_world_clips((SPEECH,), 48000, 60.0, MfccConfig(), speakers=2, n_jobs=1, seed=seed)
        files = sorted((tmp_path / cache).glob("voice-world-*.npz"))
        return [(f.name, load_arrays(f, "nsa-voice-world-features", 1, required=("frames", "lengths"))) for f in files]

    with monkeypatch.context() as m:
        m.setattr(voice, "formant_cascade", _blockwise_sosfilt)
        before = build("before")
    after = build("after")
    assert [n for n, _ in before] == [n for n, _ in after] and len(after) == 7  # 2 actions x 2 worlds, 2 worlds' pairs, speech
    for (_, (meta_b, arr_b)), (name, (meta_a, arr_a)) in zip(before, after):
        assert meta_a["labels"] == meta_b["labels"] and meta_a["groups"] == meta_b["groups"], name
        for k in ("frames", "lengths"):
            assert arr_a[k].dtype == arr_b[k].dtype and np.array_equal(arr_a[k], arr_b[k]), (name, k)
