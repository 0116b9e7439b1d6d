"""tools/crop_checks.py's pre-registered rule (/tmp/nsa_coord/Y_crops.md, 00:51 UTC; docs/results/
real_voices.md "Session 23: Y, round 2"): a variant is eligible only when each synthetic check is
within 1 point of the shipped recipe's; of two eligible, the higher cropped-dev accuracy, within a
point the one with fewer crops. The whole-clip CV never trains on a test speaker's crops and scores
whole clips only."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from tools.crop_checks import cv_whole, select

CHECKS = ("S1 dev", "S2 corpus P09-P16", "S3 synthetic CV")


def _row(s1: float, s2: float, s3: float, cut: float) -> dict[str, float]:
    return {"S1 dev": s1, "S2 corpus P09-P16": s2, "S3 synthetic CV": s3, "cropped dev (record)": cut}


@settings(derandomize=True, max_examples=200, deadline=None)
@given(base=st.lists(st.integers(50, 100), min_size=3, max_size=3),
       d1=st.lists(st.integers(-3, 3), min_size=3, max_size=3), d2=st.lists(st.integers(-3, 3), min_size=3, max_size=3),
       c1=st.integers(0, 100), c2=st.integers(0, 100))
def test_eligibility_and_selection(base, d1, d2, c1, c2) -> None:
    res = {"shipped": _row(*(b / 100 for b in base), 0.5),
           "v1": _row(*((b + d) / 100 for b, d in zip(base, d1)), c1 / 100),
           "v2": _row(*((b + d) / 100 for b, d in zip(base, d2)), c2 / 100)}
    got = select(res, ["v1", "v2"], {"shipped": 0, "v1": 900, "v2": 450})
    for v, d in (("v1", d1), ("v2", d2)):
        assert (v in got["eligible"]) == all(x >= -1 for x in d)
    if not got["eligible"]:
        assert got["chosen"] is None
    elif len(got["eligible"]) == 1:
        assert got["chosen"] == got["eligible"][0]
    else:
        assert got["chosen"] == ("v2" if c2 >= c1 - 1 else "v1")


class _Nearest:
    """A 'classifier' that remembers its training clips: predicts the label of the identical clip."""

    def __init__(self, X, y, g):
        self.seen = {float(A[0, 0]): lab for A, lab in zip(X, y)}
        self.groups = set(g)

    def predict(self, A):
        return self.seen.get(float(A[0, 0]), "none"), None


def test_cv_trains_on_no_test_speakers_crops_and_scores_whole_clips() -> None:
    speakers = [f"W{i:03d}" for i in range(20)]
    whole = ([np.full((5, 2), float(i)) for i in range(80)], [("laugh", "cry")[i % 2] for i in range(80)],
             [speakers[i // 4] for i in range(80)])
    # each whole clip's crop carries its value: a fold that trained on a test speaker's crop would recall it
    crops = ([np.full((3, 2), float(i)) for i in range(80)], list(whole[1]), list(whole[2]))
    fits: list[_Nearest] = []

    def fit(X, y, g):
        fits.append(_Nearest(X, y, g))
        return fits[-1]

    got = cv_whole(whole, crops, fit)
    assert got["accuracy"] == 0.0  # nothing of a test speaker was ever seen
    assert got["clips"] == 80 and got["crops"] == 80 and len(fits) == 5
    assert all(len(f.groups) == 16 for f in fits)
