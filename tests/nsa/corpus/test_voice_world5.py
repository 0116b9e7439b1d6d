"""Voice world 5 (nsa.corpus.voice_world, ``version=5``; not the shipped world): its world-4 take
underneath is unchanged, and each mechanism of spectral motion does what docs/CORPUS.md says
(per-call vowel and f0 steps in laughs, a sneeze's explosive release, steadier takes)."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.corpus.voice_world import SNEEZE_RELEASE_S, WORLD_SR, WORLD_VERSION, world_take
from nsa.hmm.takes import audio_features

FPS = 60.0
SPEAKERS = range(200, 224)  # held out from the shipped classifier's 0-119; world seed 0


def _features(audio: np.ndarray) -> np.ndarray:
    from nsa.classify import default_features

    return audio_features(audio, WORLD_SR, FPS, default_features())


def _dc(A: np.ndarray) -> float:
    """Mean |delta c1-12| per frame over the frames within 10 dB of the peak (tools/world_dynamics.py)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[3] / "tools" / "world_dynamics.py"
    spec = importlib.util.spec_from_file_location("world_dynamics", path)
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod.take_dynamics(A)["dc"]


def test_world_5_is_world_4_plus_its_mechanisms_and_not_shipped() -> None:
    print("[seed] world 0, speakers 3 and 200-223")
    assert WORLD_VERSION == 4
    a4, i4 = world_take(3, "laugh", channel=False)
    assert np.array_equal(a4, world_take(3, "laugh", channel=False, version=4)[0])
    a5, i5 = world_take(3, "laugh", channel=False, version=5)
    assert len(a5) == len(a4) and i5["version"] == 5 and i4["motion"] is None
    assert -1.0 <= i5["motion"] <= 1.0
    names5 = [e for e in i5["events"] if e[0] not in ("onset",)]
    assert names5 == i4["events"]  # same timing: world 5 adds motion, not new calls or phases
    strengths = [world_take(i, "cry", channel=False, version=5)[1]["motion"] for i in SPEAKERS]
    assert min(strengths) < -0.3 and max(strengths) > 0.3  # steadier and livelier takes both
    with pytest.raises(ValueError, match="voice world version 3"):
        world_take(3, "laugh", version=3)


def test_a_world_5_laughs_calls_differ_more_from_each_other_than_within() -> None:
    """Per-call vowel and f0 steps (Bachorowski et al. 2001): the distance between consecutive
    calls' mean cepstra, against the spread of frames about their own call's mean, is larger
    in world 5 than in the same takes of world 4 and exceeds 1."""
    ratios: dict[int, list[float]] = {4: [], 5: []}
    for i in SPEAKERS:
        if world_take(i, "laugh", channel=False, version=5)[1]["motion"] < 0.4:
            continue
        for v in (4, 5):
            audio, info = world_take(i, "laugh", channel=False, version=v)
            A = _features(audio)
            calls = [(int(on * FPS) + 1, int(off * FPS)) for name, on, off in info["events"]
                     if name == "call:voiced" and off - on > 0.12]
            means, within = [], []
            for a, b in calls:
                C = A[a:b, 1:13]
                if len(C) >= 3:
                    means.append(C.mean(axis=0))
                    within.append(np.sqrt(((C - C.mean(axis=0)) ** 2).sum(axis=1)).mean())
            if len(means) >= 3:
                between = np.linalg.norm(np.diff(np.array(means), axis=0), axis=1).mean()
                ratios[v].append(between / np.mean(within))
    print("between/within calls, world 4:", np.round(ratios[4], 2).tolist(), "world 5:", np.round(ratios[5], 2).tolist())
    assert len(ratios[5]) >= 4
    assert np.median(ratios[5]) > 1.0
    assert np.median(np.array(ratios[5]) - np.array(ratios[4])) > 0.1


def test_a_world_5_sneeze_has_an_explosive_release_of_the_stated_length() -> None:
    """The release (SNEEZE_RELEASE_S, tens of ms): in a livelier take (motion > 0.3) the burst's
    2.5 ms envelope comes within 6 dB of the burst's loudest inside the release, >= 20 dB above
    the quiet before it, sooner than the same take's world-4 burst does; steadier takes keep
    world 4's burst."""
    hop = int(0.0025 * WORLD_SR)

    def rise(audio: np.ndarray, on: float, off: float) -> tuple[float, float]:
        rms = np.sqrt(np.convolve(audio.astype(float) ** 2, np.ones(hop) / hop, "same"))
        db = 20 * np.log10(rms + 1e-9)
        a, b = int(on * WORLD_SR), int(off * WORLD_SR)
        before = float(np.median(db[max(0, a - int(0.02 * WORLD_SR)):a - hop]))
        first = int(np.flatnonzero(db[a:b] >= db[a:b].max() - 6.0)[0])
        return first / WORLD_SR, float(db[a:b].max() - before)

    t4, t5 = [], []
    for i in SPEAKERS:
        audio, info = world_take(i, "sneeze", channel=False, version=5)
        releases = [(on, off) for name, on, off in info["events"] if name == "release"]
        if info["motion"] <= 0:
            assert not releases
            continue
        bursts = [(on, off) for name, on, off in info["events"] if name == "burst"]
        assert len(releases) == len(bursts)
        if info["motion"] < 0.3:
            continue
        old, _ = world_take(i, "sneeze", channel=False)
        for (on, off), (r_on, r_off) in zip(bursts, releases):
            lo, hi = SNEEZE_RELEASE_S
            assert r_on == on and lo <= r_off - r_on <= hi
            t, jump = rise(audio, on, off)
            assert t <= r_off - r_on + 0.005 and jump >= 20.0
            t5.append(t)
            t4.append(rise(old, on, off)[0])
    print("release rise (ms) world 4:", np.round(np.array(t4) * 1000, 1).tolist(),
          "world 5:", np.round(np.array(t5) * 1000, 1).tolist())
    assert len(t5) >= 5 and np.median(t5) < np.median(t4)


def test_world_5_spans_world_4s_spectral_motion_on_both_sides() -> None:
    """Steadier takes (k < 0) change spectrally less than their world-4 take, livelier laughs
    and sneezes (k > 0.5) more; so the spread of mean |delta c| over world-5 takes is wider."""
    diffs: dict[str, list[float]] = {"steadier": [], "livelier": []}
    dc: dict[int, list[float]] = {4: [], 5: []}
    for action in ("laugh", "sneeze"):
        for i in SPEAKERS:
            a5, info = world_take(i, action, channel=False, version=5)
            a4, _ = world_take(i, action, channel=False)
            d4, d5 = _dc(_features(a4)), _dc(_features(a5))
            dc[4].append(d4)
            dc[5].append(d5)
            if info["motion"] < -0.3:
                diffs["steadier"].append(d5 - d4)
            elif info["motion"] > 0.5:
                diffs["livelier"].append(d5 - d4)
    print({k: np.round(v, 2).tolist() for k, v in diffs.items()}, "sd world 4 / 5:", np.std(dc[4]), np.std(dc[5]))
    assert np.median(diffs["steadier"]) < 0 < np.median(diffs["livelier"])
    assert np.std(dc[5]) > np.std(dc[4])
