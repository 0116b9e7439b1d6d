"""Cough against sneeze where the physiology is known (synthetic voices): a classifier trained on
voice-world sneezes and generated coughs keeps a new speaker's sneeze with its 'ah-ah' build a
sneeze and rejects generated cough bouts of a seed it never heard. (On real recordings the same
distinction does not transfer: docs/results/classifier_open_set.md, "Cough against sneeze".)"""

from __future__ import annotations

import numpy as np
import pytest

from nsa.features import mfcc

FPS = 60.0


@pytest.mark.slow  # 40-50 voice-world takes and 24 generated coughs synthesised: 12 s at load 4
def test_sneezes_with_their_build_stay_sneezes_and_held_out_cough_bouts_are_other() -> None:
    """Synthetic only: sneezes of voice-world speakers 0-23 (``nsa.corpus.voice_world``) against
    generated coughs (seed 0) as ``other``; new speakers' sneezes with an 'ah-ah' build stay
    sneezes and generated cough bouts of a seed it never heard (7) come out ``other``. The
    softmax decides alone (``max_false_reject=0``): the floor and the distance check spend a
    false-rejection budget on every class, which is not what this test is about."""
    from nsa.classify import ActionClassifier, generated_other
    from nsa.corpus.voice_world import world_take

    sr = 48000  # the corpus channel (generated_other) works at the corpus's rate

    def frames(x: np.ndarray) -> np.ndarray:
        return mfcc(x, sr, FPS)

    X = [frames(world_take(i, "sneeze", 1, 0, sr)[0]) for i in range(24)]
    coughs = [A for _, A in generated_other(16, seed=0, sr=sr, fps=FPS, families=["cough"])]
    clf = ActionClassifier(sr=sr, max_false_reject=0.0).fit(X + coughs, ["sneeze"] * len(X) + ["other"] * len(coughs),
                                      [f"W{i}" for i in range(len(X))] + [f"g{i}" for i in range(len(coughs))])
    built = []
    for i in range(40, 80):
        x, info = world_take(i, "sneeze", 1, 0, sr)
        if any(ev[0] == "ah" for ev in info["events"]):
            built.append(frames(x))
        if len(built) == 8:
            break
    kept = [clf.predict(A)[0] for A in built]
    rejected = [clf.predict(A)[0] for _, A in generated_other(8, seed=7, sr=sr, fps=FPS, families=["cough"])]
    print(f"[cough vs sneeze] built sneezes -> {kept}; held-out coughs -> {rejected}")
    assert np.mean([k == "sneeze" for k in kept]) >= 0.75
    assert np.mean([r == "other" for r in rejected]) >= 0.75
