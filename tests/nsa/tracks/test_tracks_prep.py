"""TracksPreprocessor: identity shift + unscaled PCA on named channels, stored with its kind."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from nsa.errors import InputError, ModelFileError
from nsa.hmm.modelfile import build_preprocessor
from nsa.prep.tracks import PARAM_RMS, TracksPreprocessor, preprocessor_kind

CH = ("jawOpen", "eyeBlinkLeft", "mouthSmileLeft", "browInnerUp")


def _takes(rng, channels=CH):
    out = []
    for p, offset in (("P01", 0.0), ("P02", 0.2)):
        for _ in range(2):
            z = rng.normal(0, 1, (200, 2))
            x = np.column_stack([z[:, 0], z[:, 0] * 0.5, z[:, 1], 0.01 * rng.normal(0, 1, 200)]) + offset
            out.append(SimpleNamespace(markers=x[:, :len(channels), None], channels=channels, performer=p))
    return out


def test_fit_shift_pca_and_storage(rng) -> None:
    takes = _takes(rng)
    prep = TracksPreprocessor(variance=0.95).fit(takes)
    assert preprocessor_kind(prep) == "tracks" and prep.channels_ == CH
    np.testing.assert_allclose(prep.offset_for("P02")[:, 0], -0.2 * np.ones(4), atol=0.05)
    assert prep.n_components_ == 2  # two latent motions; the 0.01-noise channel is not a component
    X = prep.normalise_markers(takes[2].markers, "P02")
    Xr = prep.inverse(prep.transform(takes[2].markers, "P02"))
    assert Xr.shape == X.shape == (200, 4, 1)
    assert np.sqrt(((Xr - X) ** 2).mean()) < 0.02
    # parameters in one global unit (total std PARAM_RMS), whatever the channels' own units
    V = np.concatenate([prep.transform(t.markers, t.performer) for t in takes])
    assert abs(np.sqrt(V.var(0).sum()) / PARAM_RMS - 1) < 0.05
    big = TracksPreprocessor().fit([type(t)(markers=t.markers * 1000, channels=CH, performer=t.performer)
                                    for t in takes])
    np.testing.assert_allclose(big.transform(takes[0].markers * 1000, "P01"),
                               prep.transform(takes[0].markers, "P01"), rtol=1e-6, atol=1e-6)
    back = build_preprocessor({k: v for k, v in prep.to_arrays().items()}, path=None)
    assert isinstance(back, TracksPreprocessor) and back.channels_ == CH
    np.testing.assert_array_equal(back.transform(takes[0].markers, "P01"), prep.transform(takes[0].markers, "P01"))
    bad = prep.to_arrays()
    bad["prep_offsets"] = bad["prep_offsets"][:, :2]
    with pytest.raises(ModelFileError, match="inconsistent shapes"):
        TracksPreprocessor.from_arrays(bad)


def test_mixed_channel_sets_are_refused(rng) -> None:
    takes = _takes(rng)
    takes[3] = SimpleNamespace(markers=takes[3].markers[:, :3], channels=CH[:3], performer="P02")
    with pytest.raises(InputError, match=r"missing \['browInnerUp'\]"):
        TracksPreprocessor().fit(takes)
