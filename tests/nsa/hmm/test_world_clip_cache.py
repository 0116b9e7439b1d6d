"""The voice world's cached events (``cached_world_clips``): a set of actions is put together
from each action's own cache file, bit for bit what ``world_clips`` makes of the set, so a bank of
two actions and the default bank of four share the world's work (on a fresh machine's test run
a laugh-and-sneeze bank's build used to make its own world three times over)."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.features import MfccConfig
from nsa.hmm import bank_classifier as bc
from nsa.markers import ACTIONS

SR, FPS, SPEAKERS, FIRST = 16000, 60.0, 3, 230  # held-out speakers, so no other test's world cache


@pytest.fixture
def made(tmp_path, monkeypatch) -> list[tuple[int, tuple[str, ...]]]:
    """(speaker, actions) of every take set the world synthesised, in a fresh cache."""
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    calls: list[tuple[int, tuple[str, ...]]] = []
    real = bc._speaker_clips

    def counted(index, actions, *args):
        calls.append((index, tuple(actions)))
        return real(index, actions, *args)

    monkeypatch.setattr(bc, "_speaker_clips", counted)
    return calls


def _same(a, b) -> None:
    assert a[1] == b[1] and a[2] == b[2]
    assert len(a[0]) == len(b[0])
    for x, z in zip(a[0], b[0]):
        assert x.dtype == z.dtype and x.shape == z.shape and np.array_equal(x, z)


def _cached(actions, version=None):
    return bc.cached_world_clips(actions, SR, FPS, MfccConfig(), SPEAKERS, 1, first=FIRST, version=version)


def _direct(actions, version=None):
    got = bc.world_clips(actions, SR, FPS, MfccConfig(), SPEAKERS, n_jobs=1, first=FIRST, version=version)
    # what a cache file gives back: the frames stored as float32
    return [x.astype(np.float32).astype(float) for x in got[0]], got[1], got[2]


def test_two_action_sets_share_each_actions_takes(made) -> None:
    pair = ("laugh", "sneeze")
    got = _cached(pair)
    assert sorted(made) == sorted((i, (a,)) for i in range(FIRST, FIRST + SPEAKERS) for a in pair)
    made.clear()
    every = _cached(ACTIONS)
    assert sorted(made) == sorted((i, (a,)) for i in range(FIRST, FIRST + SPEAKERS) for a in ("cry", "yawn"))
    made.clear()
    assert _cached(ACTIONS)[1] == every[1] and _cached(pair)[1] == got[1] and _cached(("yawn",))[1][0] == "yawn"
    assert made == []  # all of it from the cache now
    _same(got, _direct(pair))
    _same(every, _direct(ACTIONS))
    assert every[1][:4] == list(ACTIONS) and every[2][:4] == [f"W{FIRST + 1:03d}"] * 4  # speaker by speaker


def test_a_speaker_without_an_event_of_one_action_keeps_the_order() -> None:
    A = [np.full((4, 2), k, dtype=float) for k in range(5)]
    parts = [([A[0], A[1]], ["laugh", "laugh"], ["W009", "W010"]),
             ([A[2], A[3], A[4]], ["cry", "cry", "cry"], ["W008", "W009", "W010"])]
    X, y, g = bc._speaker_major(("laugh", "cry"), parts)
    assert g == ["W008", "W009", "W009", "W010", "W010"]
    assert y == ["cry", "laugh", "cry", "laugh", "cry"]
    assert [int(x[0, 0]) for x in X] == [2, 0, 3, 1, 4]
