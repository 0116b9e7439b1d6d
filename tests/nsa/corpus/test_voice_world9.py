"""Voice world 9 (nsa.corpus.voice_world, ``version=9``; not the shipped world): world 8 with world 5's
steady/varied axis on a sneeze's frication too (``_steady_frication``: in a sneeze with k < 0 the posture
and the aspiration-to-frication ratio held over each burst, a stationary noise spectrum) and breathiness
by sex (``MODAL_BREATHINESS_9``: women and children breathier than men, from the same draw)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import nsa.corpus.voice_world as vw
from nsa.corpus.voice_world import (MODAL_BREATHINESS_9, MODAL_SOURCE, SPEAKER_RANGES, WORLD_VERSION, WORLD_VERSIONS,
                                    _steady_frication, _vary_vowel, sample_speaker, sneeze, world_take)

WORLD_SEED = 0
SPEAKERS = range(200, 212)  # held out from the shipped classifier's 0-119
ARTICULATORS = ("jaw_open", "lip_corner_pull", "lip_round", "lip_stretch", "lip_corner_depress")


def test_modal_breathiness_follows_sex_from_the_same_draw() -> None:
    print(f"[seed] world {WORLD_SEED}, speakers 0-399")
    s6 = [sample_speaker(i, WORLD_SEED, version=6) for i in range(400)]
    s9 = [sample_speaker(i, WORLD_SEED, version=9) for i in range(400)]
    lo6, hi6 = MODAL_SOURCE["breathiness"]
    by_group: dict[str, list[float]] = {}
    for a, b in zip(s6, s9):
        assert {**a.to_dict(), "breathiness": 0} == {**b.to_dict(), "breathiness": 0}  # every other trait
        if a.jitter > MODAL_SOURCE["jitter"][1]:  # the rough minority (jitter 1.5-6 %) as world 6's
            assert b.breathiness == a.breathiness
            continue
        lo, hi = MODAL_BREATHINESS_9[b.group]
        assert b.breathiness == pytest.approx(lo + (hi - lo) * (a.breathiness - lo6) / (hi6 - lo6))
        by_group.setdefault(b.group, []).append(b.breathiness)
    med = {g: float(np.median(v)) for g, v in by_group.items()}
    print(f"modal speakers' median breathiness by group: {med}")
    assert med["female"] > med["male"] + 0.05 and med["child"] > med["male"] + 0.05


def _sneeze_script(index: int) -> Any:
    spk = sample_speaker(index, WORLD_SEED, version=9)
    rng = np.random.default_rng([WORLD_SEED, index, 2, 1, 0x3071D])
    lead, trail = (float(rng.uniform(*SPEAKER_RANGES[k])) for k in ("lead_s", "trail_s"))
    s = sneeze(spk, rng, lead, trail)
    _vary_vowel(s, rng)
    return s


@pytest.mark.parametrize("index", [201, 204, 207])
def test_steady_frication_holds_the_posture_and_the_noise_mixture(index: int) -> None:
    print(f"[seed] world {WORLD_SEED}, speaker {index}'s sneeze script")
    s = _sneeze_script(index)
    before = {k: v.copy() for k, v in s.tracks.items()}
    _steady_frication(s, 0.0)
    assert all(np.array_equal(before[k], s.tracks[k]) for k in before)  # amount 0: world 8's
    _steady_frication(s, 1.0)
    noise0 = before["frication"] + before["aspiration"]
    noise1 = s.tracks["frication"] + s.tracks["aspiration"]
    np.testing.assert_allclose(noise1, noise0, atol=1e-12)  # the level is the burst's own
    assert np.array_equal(s.tracks["voicing"], before["voicing"]) and np.array_equal(s.tracks["f0_rel"], before["f0_rel"])
    bursts = [(on, off) for name, on, off in s.events if name == "burst"]
    assert bursts and len([e for e in s.events if e[0] == "steady"]) == len(bursts)
    for on, off in bursts:
        held = (s.t >= on) & (s.t <= off) & (noise0 >= 0.05 * noise0[(s.t >= on) & (s.t <= off)].max())
        share = s.tracks["aspiration"][held] / noise1[held]
        assert np.ptp(share) < 1e-9  # one aspiration-to-frication ratio over the burst
        for key in ARTICULATORS:
            assert np.ptp(s.tracks[key][held]) < 1e-9, key  # one posture
        moved = max(np.ptp(before[key][held]) for key in ARTICULATORS)
        print(f"burst {on:.2f}-{off:.2f} s: world 8's articulators ranged {moved:.3f} there")
    outside = s.t < bursts[0][0] - 0.05
    assert all(np.array_equal(before[k][outside], s.tracks[k][outside]) for k in before)  # the build untouched


def test_world_9_is_world_8_but_for_steady_sneezes_and_breathiness(monkeypatch: pytest.MonkeyPatch,
                                                                   sd: Any) -> None:
    print(f"[seed] world {WORLD_SEED}, speakers {SPEAKERS.start}-{SPEAKERS.stop - 1}")
    assert WORLD_VERSION == 4 and 9 in WORLD_VERSIONS
    from nsa.classify import default_features

    monkeypatch.setattr(vw, "MODAL_BREATHINESS_9", {g: MODAL_SOURCE["breathiness"] for g in MODAL_BREATHINESS_9})
    a8, i8 = world_take(SPEAKERS[0], "laugh", seed=WORLD_SEED, version=8)
    a9, i9 = world_take(SPEAKERS[0], "laugh", seed=WORLD_SEED, version=9)
    assert np.array_equal(a8, a9) and i9["channel"] == i8["channel"] and i9["version"] == 9
    halves = set()
    lag8: dict[int, list[float]] = {8: [], 9: []}
    for i in SPEAKERS:
        x8, j8 = world_take(i, "sneeze", 1, WORLD_SEED, sd.SR, channel=False, version=8)
        x9, j9 = world_take(i, "sneeze", 1, WORLD_SEED, sd.SR, channel=False, version=9)
        steady = j8["motion"] < 0
        halves.add(steady)
        assert np.array_equal(x8, x9) != steady, (i, j8["motion"])  # only k < 0 sneezes change
        if steady:
            for v, x in ((8, x8), (9, x9)):
                lag8[v].append(sd.pair_table(x.astype(float), sd.SR, default_features(), with_f0=False)["lag_dc"][0][-1])
    assert halves == {True, False}
    m8, m9 = (float(np.nanmean(lag8[v])) for v in (8, 9))
    print(f"k < 0 sneezes, clean: mean lag-8 change world 8 {m8:.2f}, world 9 {m9:.2f} ({len(lag8[8])} takes)")
    assert m9 < m8  # the held posture and noise mixture change the spectrum less
