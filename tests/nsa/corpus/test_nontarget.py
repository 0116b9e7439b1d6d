"""The voice world's coughs and sighs (``nsa.corpus.nontarget``): a cough has its three phases in
order (an inspiration, a compression with the glottis closed, an explosive burst of 30-50 ms that
rises within a few ms, a falling turbulent phase, sometimes a voiced end) and bouts at 0.3-0.5 s
onset to onset; a sigh's expiration outlasts its inspiration and its mouth opens less than any
unstifled yawn's; the audio is silent in the compression and loudest at the burst; a take is
reproducible and bad input is refused."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.corpus import nontarget as nt
from nsa.corpus.voice_world import sample_speaker

SR = 16000


def _script(kind: str, index: int, take: int):
    spk = sample_speaker(index)
    rng = np.random.default_rng([0, index, take])
    return (nt.cough if kind == "cough" else nt.sigh)(spk, rng, 0.5, 0.5)


def _phases(script, name: str) -> list[tuple[float, float]]:
    return [(a, b) for n, a, b in script.events if n == name]


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 400), st.integers(1, 5))
def test_a_cough_has_its_phases_in_order_and_its_literature_lengths(index: int, take: int) -> None:
    s = _script("cough", index, take)
    (inh,) = _phases(s, "inhale")
    bursts, mids = _phases(s, "burst"), _phases(s, "intermediate")
    assert nt.BOUT[0] <= len(bursts) <= nt.BOUT[1] and len(mids) == len(bursts)
    assert inh[1] + nt.COMPRESSION_S[0] - 1e-9 <= bursts[0][0] <= inh[1] + nt.COMPRESSION_S[1] + 1e-9
    for (b0, b1), (m0, m1) in zip(bursts, mids):
        assert nt.BURST_S[0] - 1e-9 <= b1 - b0 <= nt.BURST_S[1] + 1e-9
        assert m0 == b1 and m1 - b0 <= nt.COUGH_S[1] + 1e-9
    if len(bursts) == 1:
        assert mids[0][1] - bursts[0][0] >= nt.COUGH_S[0] - 1e-9
    gaps = np.diff([b0 for b0, _ in bursts])
    assert np.all((gaps >= nt.BOUT_INTERVAL_S[0] - 1e-9) & (gaps <= nt.BOUT_INTERVAL_S[1] + 1e-9))
    for v0, v1 in _phases(s, "voiced"):  # the third phase closes its cough
        assert any(b0 < v0 and abs(v1 - m1) < 1e-9 for (b0, _), (_, m1) in zip(bursts, mids))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 400), st.integers(1, 5))
def test_a_sighs_expiration_outlasts_its_inspiration_through_a_mouth_less_open_than_a_yawns(index: int,
                                                                                            take: int) -> None:
    s = _script("sigh", index, take)
    (i0, i1), (e0, e1) = _phases(s, "inhale")[0], _phases(s, "exhale")[0]
    assert e1 - e0 > i1 - i0 and e0 >= i1
    assert nt.SIGH_PHASES_S["inhale"][0] - 1e-9 <= i1 - i0 <= nt.SIGH_PHASES_S["inhale"][1] + 1e-9
    assert s.tracks["jaw_open"].max() <= nt.SIGH_JAW[1] + 1e-9  # an unstifled yawn opens 0.7-1.0
    assert s.tracks["voicing"][s.t < e0].max() == 0.0  # the voiced release is in the expiration only


def _level_db(x: np.ndarray, a: float, b: float) -> float:
    seg = x[int(a * SR):int(b * SR)].astype(float)
    return float(10 * np.log10(np.mean(seg ** 2) + 1e-20))


@pytest.mark.parametrize("index", [3, 17, 40])
def test_the_cough_is_silent_while_the_glottis_is_closed_and_loudest_at_its_burst(index: int) -> None:
    audio, info = nt.nontarget_take(index, "cough", channel=False)
    ev = info["events"]
    (inh,) = [(a, b) for n, a, b in ev if n == "inhale"]
    b0, b1 = next((a, b) for n, a, b in ev if n == "burst")
    burst_db = _level_db(audio, b0, b1)
    assert burst_db - _level_db(audio, inh[1] + 0.06, b0 - 0.005) > 30.0  # the compression: closed glottis
    m0, m1 = next((a, b) for n, a, b in ev if n == "intermediate")
    assert burst_db > _level_db(audio, m0 + 0.5 * (m1 - m0), m1)  # the turbulent phase falls
    # rises within a few ms: the 5 ms after the burst's onset are already within 10 dB of the burst
    assert _level_db(audio, b0 + 0.002, b0 + 0.007) > burst_db - 10.0


def test_a_take_is_reproducible_and_on_streams_of_its_own() -> None:
    a, info = nt.nontarget_take(5, "sigh", take=2, sr=SR)
    b, _ = nt.nontarget_take(5, "sigh", take=2, sr=SR)
    c, _ = nt.nontarget_take(5, "cough", take=2, sr=SR)
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.float32 and len(a) != len(c)
    assert info["speaker"] == sample_speaker(5).sid and info["channel"] is not None


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="unknown non-target 'snore'"):
        nt.nontarget_take(0, "snore")
