"""``confirm_db``: an event is also confirmed once its band level has lain ``confirm_db`` over the
reader's floor for ``CONFIRM_HOLD_S`` (0.15 s) in a row (real_voices.md "Session 30: L").

Why: with ``level_s`` alone (N2) the 0.1 s level must lie ``on_db`` (8 dB) over the reader's floor, a
low percentile of a room's babble, and a cry's first sobs or a yawn's opening lie only 1-7 dB over
the babble's median: live announced them 0.5-3 s after they were audible. Babble's level rises over
its 20th percentile by a few dB only for a syllable's moment; a voice stays up.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from nsa.errors import InputError
from nsa.features import StreamingMfcc, mfcc
from nsa.hmm.takes import features_config
from nsa.live.events import CONFIRM_HOLD_S, LEVEL_S, EventDetector, StreamingLevel, band_level, detect_events

SR, FPS = 48000, 60
_DB = 10 / np.log(10)
P = {"level_s": 0.0}
N2 = {"level_s": LEVEL_S}
N3 = {"level_s": LEVEL_S, "confirm_db": 4.5}


def _floor_drop(frames: int = 600, step: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """A babble dip as the detector sees it: column 0 steps up 15 dB at ``step`` (the front end's
    floor fell; the plain detector starts an event there) while the band level stays at -45 dB
    with a little frame-to-frame wobble (dB values; natural log as the detector reads them below)."""
    wobble = np.random.default_rng(7).normal(0.0, 0.7, frames)
    return np.where(np.arange(frames) >= step, 15.0, 0.0) + 3.0 + wobble, -45.0 + wobble


def _decisions(det: EventDetector, column_db: np.ndarray, level_db: np.ndarray) -> list[int]:
    return [k for k, (c, v) in enumerate(zip(column_db / _DB, level_db / _DB)) if det.push(c, False, v) == "onset"]


def test_a_voice_a_few_db_over_the_babble_is_announced_after_the_hold() -> None:
    """The floor drop at frame 100, then a voice from frame 160 that lifts the level 5 dB (under
    on_db): announced on frame 172, from the plain detector's onset (the 0.1 s mean lies 4.5 dB up
    from about the step's fourth frame, and then for the 9 frames of the hold). Without confirm_db
    (N2) the level never lies on_db over the floor and nothing is announced."""
    column, level = _floor_drop()
    level = level + np.where((np.arange(600) >= 160) & (np.arange(600) < 280), 5.0, 0.0)
    det = EventDetector(fps=FPS, **N3)
    assert det.confirm_hold == round(CONFIRM_HOLD_S * FPS) == 9
    assert _decisions(det, column, level) == [172] and det.onset_frame == 100
    assert _decisions(EventDetector(fps=FPS, **N2), column, level) == []
    assert [(e.onset, e.offset) for e in detect_events(column / _DB, EventDetector(fps=FPS, **N3),
                                                       level=level / _DB)] == [(100, 600)]


def test_moments_over_the_margin_shorter_than_the_hold_confirm_nothing() -> None:
    """Babble's syllables: the level 6 dB up for 9 frames in every 30, through a 12 s floor-drop
    event: its 0.1 s mean never lies 4.5 dB up for the whole hold, so nothing is announced. The
    same syllables two frames longer are held long enough: what a voice is."""
    column, level = _floor_drop(frames=900)
    assert _decisions(EventDetector(fps=FPS, **N3), column, level + np.where(np.arange(900) % 30 < 9, 6.0, 0.0)) == []
    assert len(_decisions(EventDetector(fps=FPS, **N3), column,
                          level + np.where(np.arange(900) % 30 < 11, 6.0, 0.0))) == 1


def test_the_window_counts_from_the_plain_detectors_decision() -> None:
    """The level 5 dB up on the 32 frames up to the floor drop's decision, then back: the frames
    before the plain detector's decision are not the event's, so nothing is announced."""
    column, level = _floor_drop()
    level = level + np.where((np.arange(600) >= 70) & (np.arange(600) < 102), 5.0, 0.0)
    det = EventDetector(fps=FPS, **N3)
    assert _decisions(det, column, level) == [] and det.onset_frame == 100


def test_a_loud_onset_is_still_announced_on_the_plain_detectors_frame() -> None:
    """confirm_db only adds confirmations: a 20 dB step is announced where N2 announces it."""
    e = np.r_[np.full(120, -60.0), np.full(60, -40.0), np.full(120, -60.0)]
    n2 = _decisions(EventDetector(fps=FPS, **N2), e, e)
    assert n2 == [121] and _decisions(EventDetector(fps=FPS, **N3), e, e) == n2


@settings(derandomize=True, max_examples=40, deadline=None)
@given(frames=st.integers(30, 400), seed=st.integers(0, 2 ** 16), confirm_db=st.floats(0.5, 7.5))
def test_level_s_zero_is_the_plain_detector_whatever_confirm_db(frames: int, seed: int, confirm_db: float) -> None:
    """``level_s = 0`` is the plain detector exactly: confirm_db is not read without the level."""
    print(f"seed {seed}")
    rng = np.random.default_rng(seed)
    e = (-60.0 + np.cumsum(rng.normal(0.0, 2.0, frames)) + np.where(rng.random(frames) < 0.1, 20.0, 0.0)) / _DB
    plain, with_db = EventDetector(fps=FPS, **P), EventDetector(fps=FPS, level_s=0.0, confirm_db=confirm_db)
    assert [(plain.push(v), plain.onset_frame, plain.offset_frame) for v in e] == \
        [(with_db.push(v), with_db.onset_frame, with_db.offset_frame) for v in e]


@settings(derandomize=True, max_examples=30, deadline=None)
@given(frames=st.integers(60, 500), seed=st.integers(0, 2 ** 16))
def test_it_never_announces_later_than_without_it(frames: int, seed: int) -> None:
    """Every event N2 announces, N3 announces on the same frame or before, from the same onset."""
    print(f"seed {seed}")
    rng = np.random.default_rng(seed)
    column = -40.0 + np.cumsum(rng.normal(0.0, 1.5, frames)) + np.where(rng.random(frames) < 0.05, 15.0, 0.0)
    level = -50.0 + np.cumsum(rng.normal(0.0, 1.5, frames))
    n2, n3 = EventDetector(fps=FPS, **N2), EventDetector(fps=FPS, **N3)
    a = {n2.onset_frame: k for k, (c, v) in enumerate(zip(column / _DB, level / _DB)) if n2.push(c, False, v) == "onset"}
    b = {n3.onset_frame: k for k, (c, v) in enumerate(zip(column / _DB, level / _DB)) if n3.push(c, False, v) == "onset"}
    assert all(onset in b and b[onset] <= k for onset, k in a.items()), (a, b)


def test_confirm_db_must_lie_under_on_db() -> None:
    for bad in (-1.0, 8.0, 9.0, float("nan")):
        with pytest.raises(InputError, match="confirm_db") as info:
            EventDetector(fps=FPS, level_s=LEVEL_S, confirm_db=bad)
        assert info.value.field == "detect.confirm_db"


def test_the_live_config_takes_confirm_db(tmp_path) -> None:
    from nsa.live.config import LIVE_CONFIG, LiveConfig

    text = LIVE_CONFIG.read_text().replace("[detect]\n", "[detect]\nconfirm_db = 4.0\n", 1)
    (tmp_path / "live.toml").write_text(text)
    cfg = LiveConfig.load(tmp_path / "live.toml")
    assert EventDetector(fps=FPS, **cfg.detect).confirm_db == 4.0
    (tmp_path / "bad.toml").write_text(text.replace("confirm_db = 4.0", "confirm_db = 8.0"))
    with pytest.raises(InputError, match="confirm_db"):
        LiveConfig.load(tmp_path / "bad.toml")


def _design_take(take_id: str) -> np.ndarray:
    from nsa.corpus.make import TakeSpec, generate_take

    perf, action, k = take_id.split("_")
    spec = TakeSpec(int(perf[1:]) - 1, action, int(k), 0, 60, SR, 0.3, 1.5, "world")
    return generate_take(spec)[0].astype(np.float64)


@pytest.mark.parametrize(("take", "n2_s", "n3_s"), [("P06_cry_08", 1.13, 0.57)])
def test_a_cry_in_babble_is_announced_when_it_is_audible(take: str, n2_s: float, n3_s: float) -> None:
    """A default-corpus take whose channel adds babble at 6.5 dB SNR (a design take): the cry is
    audible from 0.32 s (its clean level 30 dB under its peak; there 4 dB over the babble's median
    level); N2 announced it at 1.13 s, N3 at 0.57 s, from the same onset. Batch == streaming."""
    x = _design_take(take)
    cfg = features_config()
    A = mfcc(x, SR, FPS, config=cfg, raw=True)
    column, level = A[:, 0], band_level(x, SR, FPS, len(A), cfg)
    det2, det3 = EventDetector(fps=FPS, **N2), EventDetector(fps=FPS, **N3)
    n2 = [k for k, (c, v) in enumerate(zip(column, level)) if det2.push(c, False, v) == "onset"]
    n3 = [k for k, (c, v) in enumerate(zip(column, level)) if det3.push(c, False, v) == "onset"]
    assert abs(n2[0] / FPS - n2_s) < 0.02 and abs(n3[0] / FPS - n3_s) < 0.02, (n2, n3)
    assert det2.onset_frame == det3.onset_frame
    m, lv, det = StreamingMfcc(SR, FPS, cfg, normalise=False), StreamingLevel(SR, FPS, cfg), EventDetector(fps=FPS, **N3)
    live = []
    for i in range(0, len(x), 256):
        for a, e in zip(m.push(x[i:i + 256]), lv.push(x[i:i + 256])):
            if det.push(float(a[0]), False, float(e)) == "onset":
                live.append(det.t - 1)
    assert live[:1] == n3[:1]
