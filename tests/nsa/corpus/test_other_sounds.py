"""The generator of non-target sounds: every family is reproducible from (seed, family, index),
differs with the seed, stays a finite clip of 2-6 s in full scale, and the families are distinct
where the classifier looks (its event features tell them apart, leave-one-out)."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.classify_features import clip_features
from nsa.corpus.other_sounds import FAMILIES, generate, other_sounds
from nsa.features import mfcc

SR = 16000


def test_each_family_is_deterministic_per_seed_and_a_plausible_clip() -> None:
    for fam in FAMILIES:
        a = generate(fam, seed=3, index=1, sr=SR, channel=False)
        np.testing.assert_array_equal(a, generate(fam, seed=3, index=1, sr=SR, channel=False))
        b = generate(fam, seed=4, index=1, sr=SR, channel=False)
        assert not (len(a) == len(b) and np.allclose(a, b)), fam
        assert a.dtype == np.float32 and np.isfinite(a).all() and np.abs(a).max() <= 1.0
        assert 2.0 <= len(a) / SR <= 6.0, fam
        assert np.sqrt(np.mean(a.astype(float) ** 2)) > 1e-4, fam  # a sound, not silence
    # the channel model's draw is part of the clip's seed too (at the corpus's 48 kHz)
    np.testing.assert_array_equal(generate("knock", seed=3, index=2), generate("knock", seed=3, index=2))
    with pytest.raises(ValueError, match="unknown family"):
        generate("giggle")


def test_families_are_distinct_in_the_classifier_features() -> None:
    """Nearest class mean (standardised features, leave-one-out) names the family of most clips:
    the families are different sounds, not one sound under seven names."""
    clips = other_sounds(4, seed=0, sr=SR, channel=False)
    F = np.stack([clip_features(mfcc(x, SR, 60.0)) for _, x in clips])
    fam = np.array([f for f, _ in clips])
    Z = (F - F.mean(0)) / (F.std(0) + 1e-9)
    right = 0
    for i in range(len(Z)):
        keep = np.arange(len(Z)) != i
        means = {f: Z[keep & (fam == f)].mean(0) for f in FAMILIES}
        right += min(means, key=lambda f: np.sum((Z[i] - means[f]) ** 2)) == fam[i]
    print(f"[families] leave-one-out nearest-mean accuracy {right}/{len(Z)}")
    assert right / len(Z) >= 0.8
