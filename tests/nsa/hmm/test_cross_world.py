"""tools/cross_world.py's pre-registered choice (docs/results/cross_synth.md, "Session 21: W,
across worlds"): the own world is excluded from the minimum, ties go to the earlier world, and a
world qualifies only by the margin over the shipped one with its dev kept."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tools.cross_world import MARGIN, TIE, select


def _acc(rows: dict[int, dict[str, float]]) -> dict[int, dict[str, float]]:
    return {n: {f"world {k}" if isinstance(k, int) else k: a for k, a in r.items()} for n, r in rows.items()}


def test_own_world_is_excluded_from_the_minimum() -> None:
    acc = _acc({4: {4: 0.10, 7: 0.70, "corpus": 0.80}, 7: {4: 0.60, 7: 0.99, "corpus": 0.90}})
    out = select(acc)
    assert out["per_world"]["4"] == pytest.approx({"min": 0.70, "mean": 0.75, "dev": 0.10})
    assert out["per_world"]["7"] == pytest.approx({"min": 0.60, "mean": 0.75, "dev": 0.99})
    assert out["chosen"] == 4 and not out["qualified"]


def test_a_tie_goes_to_the_shipped_world_and_a_margin_qualifies() -> None:
    tie = _acc({4: {4: 0.9, 7: 0.700}, 7: {4: 0.709, 7: 0.9}})
    assert select(tie)["chosen"] == 4
    win = _acc({4: {4: 0.9, 7: 0.70}, 7: {4: 0.73, 7: 0.9}, 8: {4: 0.725, 8: 0.9}})
    assert select(win) == {**select(win), "chosen": 7, "qualified": True}
    small = _acc({4: {4: 0.9, 7: 0.70}, 7: {4: 0.715, 7: 0.9}})  # chosen (beyond the tie), short of the margin
    assert select(small)["chosen"] == 7 and not select(small)["qualified"]
    low_dev = _acc({4: {4: 0.9, 7: 0.70}, 7: {4: 0.80, 7: 0.79}})
    assert select(low_dev)["chosen"] == 7 and not select(low_dev)["qualified"]


def test_missing_own_set_or_shipped_world_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="world 7"):
        select(_acc({4: {4: 0.9, 7: 0.8}, 7: {4: 0.8}}))
    with pytest.raises(ValueError, match="but its own"):
        select(_acc({4: {4: 0.9}}))
    with pytest.raises(ValueError, match="shipped world 4"):
        select(_acc({7: {7: 0.9, 4: 0.8}}))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=9, max_size=9))
def test_chosen_is_within_the_tie_of_the_best_and_qualified_implies_the_margin(a: list[float]) -> None:
    acc = _acc({4: {4: a[0], 7: a[1], 8: a[2]}, 7: {4: a[3], 7: a[4], 8: a[5]}, 8: {4: a[6], 7: a[7], 8: a[8]}})
    out = select(acc)
    per = out["per_world"]
    best = max(p["min"] for p in per.values())
    assert per[str(out["chosen"])]["min"] >= best - TIE
    earlier = [n for n in (4, 7, 8) if n < out["chosen"]]
    assert all(per[str(n)]["min"] < best - TIE for n in earlier)
    if out["qualified"]:
        assert out["chosen"] != 4 and per[str(out["chosen"])]["min"] >= per["4"]["min"] + MARGIN
