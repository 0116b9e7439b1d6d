"""Replay with an open-set classifier: four actions in one clip are four events with the right
actions; most new sounds of the non-target families it was trained on are events that are not
animated; ten
seconds of silence and a noise-only clip animate nothing."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.classify import ActionClassifier, generated_other
from nsa.features import mfcc
from nsa.live.pipeline import bank_neutral_face
from nsa.live.replay import synthesize_clip

SR, FPS = 48000, 60.0
ORDER = ("laugh", "cry", "sneeze", "yawn")


@pytest.fixture(scope="module")
def takes(tiny_corpus):
    """(action, take number, audio) of every take of the tiny corpus."""
    from nsa.dataset import Dataset

    ds = Dataset.load(tiny_corpus)
    return [(rec.action, rec.take, ds.load_take(rec).audio) for rec in ds.takes]


@pytest.fixture(scope="module")
def open_set_classifier(tiny_bank, takes):
    """Trained on take 1 of every performer and action, and generated coughs, breaths, snores,
    knocks and room noise as ``other``, one component per family (no babble, no music)."""
    X = [mfcc(a, SR, FPS, config=tiny_bank.features) for act, take, a in takes if take == 1]
    y = [act for act, take, _ in takes if take == 1]
    gen = generated_other(3, seed=0, sr=SR, fps=FPS, features=tiny_bank.features,
                          families=["cough", "breath", "snore", "knock", "room"], channel=False)
    return ActionClassifier(fps=FPS, sr=SR, features=tiny_bank.features).fit(
        X + [A for _, A in gen], y + ["other"] * len(gen), sources=[None] * len(X) + [fam for fam, _ in gen])


def _placed(clips, rng, gap_s=1.5):
    """The clips one after another (peak 0.5) in a -60 dBFS noise bed, ``gap_s`` apart."""
    parts, starts, t = [rng.normal(0, 1e-3, int(gap_s * SR))], [], gap_s
    for x in clips:
        x = np.asarray(x, dtype=np.float32)
        parts += [0.5 * x / np.abs(x).max() + rng.normal(0, 1e-3, len(x)), rng.normal(0, 1e-3, int(gap_s * SR))]
        starts.append(t)
        t += len(x) / SR + gap_s
    return np.concatenate(parts).astype(np.float32), starts


@pytest.mark.slow  # two 20-25 s clips synthesised through the bank (about a minute at load 10)
def test_four_actions_are_four_events_and_other_sounds_are_not_animated(
        tiny_bank, takes, open_set_classifier, rng) -> None:
    from nsa.corpus.other_sounds import generate

    take2 = {act: a for act, take, a in takes if take == 2}
    sig, starts = _placed([take2[a] for a in ORDER], rng)
    _, info = synthesize_clip(tiny_bank, sig, open_set_classifier)
    got = [(round(e["start_s"], 2), e["action"], e["animated"], round(e["confidence"], 2)) for e in info["events"]]
    print("[four actions]", got, [round(s, 2) for s in starts])
    assert [e["action"] for e in info["events"]] == list(ORDER)
    assert all(e["animated"] for e in info["events"])
    assert all(abs(e["start_s"] - s) < 0.5 for e, s in zip(info["events"], starts))
    # new clips (another seed) of non-target families it was trained on: events that are not animated.
    # (Families it never heard: with 2 takes per action the classifier cannot know babble is not an
    # action (clip features v3 call it a sneeze); unheard families are tested where the actions
    # have enough clips to calibrate the distance check: tests/nsa/test_classify.py and
    # docs/results/classifier_open_set.md.)
    others = [generate(fam, seed=5, index=i, sr=SR, channel=False)
              for i, fam in enumerate(("cough", "knock", "snore", "cough", "knock"))]
    sig, _ = _placed(others, rng)
    _, info = synthesize_clip(tiny_bank, sig, open_set_classifier)
    print("[other]", [(e["action"], e["animated"], round(e["confidence"], 2)) for e in info["events"]])
    assert len(info["events"]) >= 5 and np.mean([not e["animated"] for e in info["events"]]) >= 0.6


def test_silence_and_noise_animate_nothing_with_the_classifier(tiny_bank, open_set_classifier, rng) -> None:
    neutral = bank_neutral_face(tiny_bank)
    for name, x in (("silence", np.zeros(10 * SR, dtype=np.float32)),
                    ("noise only", rng.normal(0, 10 ** (-30 / 20), 10 * SR).astype(np.float32))):
        markers, info = synthesize_clip(tiny_bank, x, open_set_classifier)
        assert not any(e["animated"] for e in info["events"]) and info["action"] == "none", name
        np.testing.assert_allclose(markers, np.broadcast_to(neutral, markers.shape))
