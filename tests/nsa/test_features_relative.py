"""``floors = "relative"``: a front end with no absolute level in it (issue 9 item 1; the diagnosis in
``docs/results/real_voices.md`` "Session 25: L"). A gain of -40..+30 dB over noise floors of
-110..-40 dBFS with digital silence anywhere moves no feature; digital silence followed by a noise
floor (and a noise floor interrupted by digital silence) starts no event at any level (item 6,
which front end 2's -70 dBFS minimum floor kept only for floors at or below -70 dBFS); streaming
equals batch; a model file without the option reads front end 2's features."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.errors import ModelFileError
from nsa.features import MfccConfig, StreamingMfcc, check_front_end, front_end_record, mfcc
from nsa.live.events import EventDetector

SR = 48000
_DB = 10 / np.log(10)
REL = dict(floors="relative")
ON_DB = EventDetector().on_db  # the detector's onset threshold (dB over its floor)


def _voice(seconds: float, floor_dbfs: float, rng: np.random.Generator) -> np.ndarray:
    """Harmonic bursts at about -13 dBFS peak, twice a second, over white noise at ``floor_dbfs``."""
    t = np.arange(int(seconds * SR)) / SR
    tone = sum(np.sin(2 * np.pi * f * t) / k for k, f in enumerate((180, 360, 540, 1080, 2160), 1))
    gate = np.clip(np.sin(2 * np.pi * 2 * t) * 4, 0, 1)
    return 0.1 * tone * gate + rng.normal(0, 10 ** (floor_dbfs / 20), t.size)


def _with_zeros(x: np.ndarray, spans: list[tuple[float, int]]) -> np.ndarray:
    y = x.copy()
    for where, n in spans:
        a = int(where * (len(y) - 1))
        y[a:a + n] = 0.0
    return y


@settings(derandomize=True, max_examples=30, deadline=None)
@given(gain_db=st.floats(-40, 30), floor_dbfs=st.floats(-110, -40),
       spans=st.lists(st.tuples(st.sampled_from([0.0, 1.0]) | st.floats(0, 1), st.integers(1, 40000)), max_size=3),
       cmvn=st.sampled_from(["none", "event"]))
def test_a_gain_moves_no_feature(gain_db: float, floor_dbfs: float, spans: list[tuple[float, int]], cmvn: str) -> None:
    """Every column of every frame equal to 1e-9 (a gain adds one constant to every log power, so
    the energy over the tracked floor and the cepstra move by float64 rounding only, ~1e-13 on logs
    of magnitude < 60 through a lifter < 12; the brief's 1e-6 is looser)."""
    rng = np.random.default_rng(int(-floor_dbfs * 1000) + len(spans))
    x = _with_zeros(_voice(1.5, floor_dbfs, rng), spans)
    g = 10 ** (gain_db / 20)
    a, b = mfcc(x, SR, cmvn=cmvn, **REL), mfcc(g * x, SR, cmvn=cmvn, **REL)
    assert np.isfinite(a).all()
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)


def test_front_end_2_moves_with_the_same_gain(rng: np.random.Generator) -> None:
    """The same check fails with ``floors = "absolute"`` (front end 2): its -70 dBFS minimum floor and
    1e-10 band floor are absolute levels (what the option is for)."""
    x = _with_zeros(_voice(1.5, -95.0, rng), [(0.3, 5000)])
    diff = np.abs(mfcc(x * 0.1, SR, floors="absolute") - mfcc(x, SR, floors="absolute"))
    print(f"front end 2: max |diff| energy {diff[:, 0].max():.2f}, cepstra {diff[:, 1:].max():.2f} at -20 dB")
    assert diff[:, 0].max() > 1.0 and diff[:, 1:].max() > 1.0


@settings(derandomize=True, max_examples=25, deadline=None)
@given(blocks=st.lists(st.integers(1, 4000), min_size=1, max_size=25), sr=st.sampled_from([48000, 16000, 44100]),
       win_s=st.sampled_from([None, 0.04]), spans=st.lists(st.tuples(st.floats(0, 1), st.integers(1, 20000)), max_size=3),
       level_floor_db=st.sampled_from([0.0, 20.0]))
def test_streaming_equals_batch(blocks: list[int], sr: int, win_s: float | None, spans: list[tuple[float, int]],
                                level_floor_db: float) -> None:
    rng = np.random.default_rng(sum(blocks) + sr)
    x = rng.normal(0, 0.1, sum(blocks))
    x[: len(x) // 3] *= 1e-4  # a quiet start then louder: the floor and level trackers have work to do
    x = _with_zeros(x, spans)
    assert_streaming_equals_batch(x, sr, blocks, win_s=win_s, level_window_s=0.2, level_floor_db=level_floor_db, **REL)


def assert_streaming_equals_batch(x: np.ndarray, sr: int, blocks: list[int], **opts) -> None:
    """``x`` pushed in ``blocks`` through ``StreamingMfcc`` gives the batch front end's raw features."""
    batch = mfcc(x, sr, 60, raw=True, **opts)
    s = StreamingMfcc(sr, 60, normalise=False, **opts)
    parts, i = [], 0
    for n in blocks:
        parts.append(s.push(x[i:i + n]))
        i += n
    parts.append(s.flush())
    stream = np.concatenate(parts)
    assert stream.shape == batch.shape and np.isfinite(batch).all()
    np.testing.assert_allclose(stream, batch, rtol=1e-9, atol=1e-9)


def _streamed_energy_db(x: np.ndarray, **opts) -> np.ndarray:
    s = StreamingMfcc(SR, 60, **opts)
    return np.concatenate([s.push(x[i:i + 480]) for i in range(0, len(x), 480)] + [s.flush()])[:, 0] * _DB


def _onsets(e_db: np.ndarray) -> int:
    det = EventDetector()
    return sum(det.push(e / _DB) == "onset" for e in e_db)


@pytest.mark.parametrize("floor_dbfs", [-110.0, -90.0, -70.0, -50.0, -40.0])
@pytest.mark.parametrize("offset", [0, 333, 799])
def test_digital_silence_then_a_noise_floor_starts_no_event(floor_dbfs: float, offset: int, rng) -> None:
    """Item 6 at every level and wherever in a frame the noise starts: the first frame with a level
    of its own is its own floor, the frames holding digital silence (the step's frame among them)
    never count. Front end 2 reads a -50 dBFS floor 12 dB over its -70 dBFS minimum: an event."""
    x = np.concatenate([np.zeros(2 * SR + offset), rng.normal(0, 10 ** (floor_dbfs / 20), 3 * SR)])
    e = _streamed_energy_db(x, **REL)
    print(f"{floor_dbfs} dBFS, offset {offset}: max {e.max():.2f} dB over the floor")
    assert e.max() < ON_DB - 2 and _onsets(e) == 0
    if floor_dbfs >= -50:
        assert _onsets(_streamed_energy_db(x, floors="absolute")) > 0


@pytest.mark.parametrize("gap_s", [0.7, 6.0])  # shorter and longer than the floor's 4 s window
@pytest.mark.parametrize("floor_dbfs", [-100.0, -50.0])
def test_a_noise_floor_interrupted_by_digital_silence_starts_no_event(gap_s: float, floor_dbfs: float, rng) -> None:
    sigma = 10 ** (floor_dbfs / 20)
    x = np.concatenate([rng.normal(0, sigma, int(1.5 * SR) + 123), np.zeros(int(gap_s * SR)),
                        rng.normal(0, sigma, 3 * SR)])
    e = _streamed_energy_db(x, **REL)
    print(f"{floor_dbfs} dBFS, gap {gap_s} s: max {e.max():.2f} dB over the floor")
    assert e.max() < ON_DB - 2 and _onsets(e) == 0


def test_digital_silence_reads_zero_and_a_voice_after_it_is_finite(rng: np.random.Generator) -> None:
    np.testing.assert_array_equal(mfcc(np.zeros(SR), SR, **REL), np.zeros((60, 13)))
    x = np.concatenate([np.zeros(SR // 2), _voice(1.0, -100.0, rng)])
    A = mfcc(x, SR, raw=True, **REL)
    assert np.isfinite(A).all() and (A[:30] == 0).all()
    assert A[30:, 0].max() * _DB > 40  # the bursts over the -100 dBFS floor


def test_an_old_record_reads_front_end_2() -> None:
    """A model file made before the option (no ``floors`` in its record) keeps computing the
    features it was trained on; one made with it records it, and the caches' keys change."""
    rec = front_end_record(MfccConfig(floors="relative"))
    assert rec["floors"] == "relative" and check_front_end(rec).floors == "relative"
    old = front_end_record(MfccConfig(floors="absolute"))
    assert "floors" not in old and check_front_end(old).floors == "absolute" and old != rec
    with pytest.raises(ModelFileError, match="floors"):
        check_front_end({**rec, "floors": "dbfs"}, path="bank.json")


@pytest.mark.xfail(strict=True, reason="a noise-gated voice has no noise floor: with every digital-silence frame "
                   "skipped the floor is the voice's own quietest passed frame, so the column peaks at 2.7 dB here "
                   "(front end 2: 41 dB over its -70 dBFS pin) and no event starts. Why floors='relative' is not the "
                   "default (docs/results/real_voices.md, Session 26: L)")
def test_a_noise_gated_voice_is_an_event() -> None:
    """P03_laugh_09 of the held-out takes through the corpus's channel model: 86 % of its samples are
    digital zeros (a gate 9.7 dB over an 8.9 dB-SNR noise passes only the voice)."""
    from nsa.corpus.make import TakeSpec, generate_take

    x = generate_take(TakeSpec(2, "laugh", 9, 0, 60, SR, 0.3, 1.5, "world"))[0].astype(np.float64)
    assert (x == 0).mean() > 0.8
    assert _onsets(mfcc(x, SR, raw=True, floors="absolute")[:, 0] * _DB) > 0
    assert _onsets(mfcc(x, SR, raw=True, **REL)[:, 0] * _DB) > 0
