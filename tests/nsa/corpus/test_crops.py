"""Cut copies of a take (nsa.corpus.crops): a prefix ends at one of the live path's decision times
after the onset (the same times LiveConfig decides at), a window holds at least first_s of the
sound and lies in the take, and cuts the sound at an edge; each kind has its own stream, so the
variants nest; no crops, no cuts."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.corpus.crops import (CROP_VARIANTS, FIRST_S, NO_CROPS, REVISE_S, SETTLE_S, Crops, decision_times,
                              take_cuts)


def test_the_decision_times_are_the_live_paths() -> None:
    from nsa.live.config import LiveConfig

    c = LiveConfig.load()
    assert (FIRST_S, REVISE_S, SETTLE_S) == (c.first_s, c.revise_s, c.settle_s)
    t = decision_times(100.0)
    assert t[0] == pytest.approx(FIRST_S) and t[-1] <= SETTLE_S + 1e-9 and t[-1] > SETTLE_S - REVISE_S
    assert np.allclose(np.diff(t), REVISE_S)
    assert list(decision_times(0.4)) == pytest.approx([0.15]) and len(decision_times(0.15)) == 0


@settings(derandomize=True, max_examples=200, deadline=None)
@given(lead=st.floats(0.0, 2.0), dur=st.floats(0.05, 12.0), trail=st.floats(0.0, 2.0),
       seed=st.integers(0, 2**31), index=st.integers(0, 500), key=st.integers(0, 3))
def test_cuts_lie_in_the_take_and_hold_the_sound(lead, dur, trail, seed, index, key) -> None:
    on, off, total = lead, lead + dur, lead + dur + trail
    cuts = take_cuts(Crops(2, 2), seed, index, key, on, off, total)
    kinds = [c[0] for c in cuts]
    assert kinds == sorted(kinds)  # prefixes first
    if dur <= FIRST_S:
        assert cuts == []
    for kind, r0, r1 in cuts:
        assert 0.0 <= r0 < r1 <= total + 1e-9
        assert min(r1, off) - max(r0, on) >= min(FIRST_S, dur) - 1e-9  # at least first_s of the sound
        if kind == "prefix":
            assert r0 == 0.0 and r1 - on == pytest.approx(decision_times(dur)[np.argmin(abs(decision_times(dur) - (r1 - on)))])
            assert r1 < off  # a prefix stops mid-event


def test_windows_cut_the_sound_at_an_edge() -> None:
    cut = [take_cuts(Crops(0, 1), s, 7, 2, 0.8, 5.4, 6.5)[0] for s in range(300)]
    assert sum(r0 > 0.8 or r1 < 5.4 for _, r0, r1 in cut) == 300
    assert any(r0 > 0.8 for _, r0, _ in cut) and any(r1 < 5.4 for _, _, r1 in cut)  # both ends get cut
    assert any(r0 < 0.8 for _, r0, _ in cut) and any(r1 > 5.4 for _, _, r1 in cut)  # and room noise is kept


def test_variants_nest_and_none_cuts_nothing() -> None:
    v1 = take_cuts(CROP_VARIANTS["v1"], 0, 3, 1, 0.5, 7.0, 8.0)
    v2 = take_cuts(CROP_VARIANTS["v2"], 0, 3, 1, 0.5, 7.0, 8.0)
    assert [c[0] for c in v1] == ["prefix", "window"] and v1[1:] == v2
    assert take_cuts(NO_CROPS, 0, 3, 1, 0.5, 7.0, 8.0) == [] and NO_CROPS.tag() == ""
    assert len({c.tag() for c in CROP_VARIANTS.values()}) == len(CROP_VARIANTS)
    assert take_cuts(Crops(0, 1), 1, 3, 1, 0.5, 7.0, 8.0) != v2  # the seed moves the cut


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="prefixes"):
        Crops(-1, 0)
    with pytest.raises(ValueError, match="sound"):
        take_cuts(Crops(1, 1), 0, 0, 0, 2.0, 1.0, 3.0)
