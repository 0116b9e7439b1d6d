"""The voice world's speech (``world_speech``, the classifier's `other`): seeded by itself, with
its own random streams (the action takes do not move: tests/nsa/corpus/test_voice_world.py hashes
them), and built to its ranges: syllables at 3-7 /s (each +-30 %), one or two phrases of 1-4 s."""

from __future__ import annotations

import numpy as np

from nsa.corpus.voice_world import SPEECH_RANGES, world_speech, world_take


def test_speech_is_seeded_and_apart_from_the_takes() -> None:
    a, info = world_speech(5, 1, 0)
    b, _ = world_speech(5, 1, 0)
    c, _ = world_speech(5, 2, 0)
    np.testing.assert_array_equal(a, b)
    assert len(a) != len(c) or not np.array_equal(a, c)
    assert info["action"] == "speech" and info["speaker"] == world_take(5, "laugh", channel=False)[1]["speaker"]


def test_speech_follows_its_ranges() -> None:
    lo, hi = SPEECH_RANGES["syllable_rate"]
    for i in range(8):
        x, info = world_speech(400 + i, channel=False)
        vowels = [(on, off) for kind, on, off in info["events"] if kind == "vowel"]
        span = info["duration_s"] - info["lead_s"] - info["trail_s"]
        # one or two phrases of 1-4 s and at most one 0.2-1 s pause
        assert 1.0 * 0.7 - 0.1 <= span <= 2 * 4.0 * 1.3 + 1.0 + 0.1, (i, span)
        rate = len(vowels) / (vowels[-1][1] - vowels[0][0])
        # syllables last 0.7-1.3 / rate; the vowels' span may hold a pause no longer than a
        # phrase (at most halving the rate) and lose the first onset and last coda (at most
        # half of a phrase of two syllables, at most doubling it)
        assert 0.7 * lo / 2 <= rate <= 2 * hi / 0.7, (i, rate)
        assert any(kind in ("stop", "fricative") for kind, _, _ in info["events"])
        voiced = x[int(vowels[0][0] * 16000):int(vowels[0][1] * 16000)]
        assert np.sqrt(np.mean(voiced ** 2)) > 10 * np.sqrt(np.mean(x[:int(0.2 * 16000)] ** 2))  # speech over the floor
