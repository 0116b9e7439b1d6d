"""tools/capture_checks.py's pre-registered diagnosis (/tmp/nsa_coord/Y_capture.md; docs/results/
real_voices.md "Session 23: Y"): a capture stage "matters" exactly when, with it, the share of
yawns called sneeze, or of cries called laugh or sneeze, rises by at least 5 points."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

import numpy as np
import pytest

from tools.capture_checks import CUT_MARGIN_S, confusion, cut_take, shares, verdict

ACTS = ("laugh", "cry", "sneeze", "yawn")


def _counts(yawn_sneeze: int, cry_laugh: int, cry_sneeze: int, n: int = 60) -> dict[str, dict[str, float]]:
    truth = ["yawn"] * n + ["cry"] * n
    pred = (["sneeze"] * yawn_sneeze + ["yawn"] * (n - yawn_sneeze)
            + ["laugh"] * cry_laugh + ["sneeze"] * cry_sneeze + ["cry"] * (n - cry_laugh - cry_sneeze))
    return shares(confusion(truth, pred, ACTS))


@settings(derandomize=True, max_examples=200, deadline=None)
@given(a=st.integers(0, 20), b=st.integers(0, 10), c=st.integers(0, 10),
       da=st.integers(-5, 6), db=st.integers(-5, 6), dc=st.integers(-5, 6))
def test_it_matters_exactly_at_three_more_of_sixty(a: int, b: int, c: int, da: int, db: int, dc: int) -> None:
    da, db, dc = max(da, -a), max(db, -b), max(dc, -c)
    got = verdict(_counts(a, b, c), _counts(a + da, b + db, c + dc))
    assert got["matters"] == (da >= 3 or db + dc >= 3)
    assert abs(got["yawn_to_sneeze_rise"] - da / 60) < 1e-12


def test_the_sessions_numbers_say_it_does_not_matter() -> None:
    """Session 23's agc diagnosis: yawn -> sneeze 0 -> 0, cry -> laugh 2 -> 1, cry -> sneeze 1 -> 1."""
    assert not verdict(_counts(0, 2, 1), _counts(0, 1, 1))["matters"]
    assert confusion(["yawn", "yawn"], ["sneeze", "other"], ACTS)["yawn"] == {
        "laugh": 0, "cry": 0, "sneeze": 1, "yawn": 0, "other": 1}


@settings(derandomize=True, max_examples=60, deadline=None)
@given(lead=st.floats(0.0, 1.5), sound=st.floats(0.2, 9.0), trail=st.floats(0.0, 1.5), clip=st.floats(2.0, 6.0))
def test_the_cuts_keep_what_they_say(lead: float, sound: float, trail: float, clip: float) -> None:
    sr = 1000
    audio = np.arange(int((lead + sound + trail) * sr), dtype=float)  # a sample's value is its index
    on, off = int(lead * sr), int((lead + sound) * sr)
    assert np.array_equal(cut_take(audio, sr, lead, lead + sound, "sound", clip), audio[on:off])
    first = cut_take(audio, sr, lead, lead + sound, "first", clip)
    assert first[0] == max(0, on - int(CUT_MARGIN_S * sr)) and len(first) <= int(clip * sr)
    last = cut_take(audio, sr, lead, lead + sound, "last", clip)
    assert last[-1] == min(len(audio), off + int(CUT_MARGIN_S * sr)) - 1 and len(last) <= int(clip * sr)
    with pytest.raises(ValueError, match="cut 'middle'"):
        cut_take(audio, sr, lead, lead + sound, "middle", clip)
