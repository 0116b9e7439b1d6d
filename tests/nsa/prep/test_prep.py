"""Identity normalisation, PCA and the Preprocessor's storage and unseen-performer path."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.errors import InputError, ModelFileError
from nsa.prep.identity import identity_offsets, identity_residual
from nsa.prep.pca import PCA
from nsa.prep.pipeline import Preprocessor


def test_identity_offsets_meet_tolerance(rng: np.random.Generator) -> None:
    frames = {p: rng.normal(0, 5, (100, 30, 3)) + rng.normal(0, 20, (30, 3)) for p in ("A", "B", "C")}
    offsets, iters = identity_offsets(frames, "B", tol=1e-9)
    assert iters == 1  # a pure shift is exact in one pass
    assert identity_residual(frames, offsets, "B") < 1e-9
    np.testing.assert_allclose(offsets["B"], 0.0)
    with pytest.raises(KeyError, match="reference"):
        identity_offsets(frames, "Z")


def test_preprocessor_identity_on_corpus(small_takes, small_prep) -> None:
    assert small_prep.identity_residual_mm_ < small_prep.identity_tol
    ref_mean = np.concatenate([small_prep.normalise_markers(t.markers, t.performer)
                               for t in small_takes if t.performer == small_prep.reference_]).mean(axis=0)
    for p in small_prep.performers_:
        x = np.concatenate([small_prep.normalise_markers(t.markers, t.performer)
                            for t in small_takes if t.performer == p])
        assert np.abs(x.mean(axis=0) - ref_mean).max() < 1e-6


def test_pca_keeps_variance_and_reconstructs(rng: np.random.Generator) -> None:
    latent = rng.normal(0, 1, (500, 4)) * np.array([10, 5, 2, 1])
    X = latent @ rng.normal(0, 1, (4, 90)) + rng.normal(0, 0.01, (500, 90)) + 7.0
    pca = PCA(0.95).fit(X)
    assert pca.explained_variance_ratio_.sum() >= 0.95
    assert pca.n_components_ <= 4
    full = PCA(1.0).fit(X)
    np.testing.assert_allclose(full.inverse(full.transform(X)), X, atol=1e-8)
    with pytest.raises(InputError, match="variance"):
        PCA(1.5).fit(X)


def test_corpus_pca_keeps_95_percent_and_reconstructs(small_takes, small_prep) -> None:
    ratio = small_prep.pca_.explained_variance_ratio_.sum()
    print(f"{small_prep.n_components_} components keep {100 * ratio:.2f}% of the variance")
    assert ratio >= 0.95
    errs = []
    total = []
    for tk in small_takes:
        X = small_prep.normalise_markers(tk.markers, tk.performer)
        Xr = small_prep.inverse(small_prep.transform(tk.markers, tk.performer))
        errs.append(((X - Xr) ** 2).sum(axis=2).ravel())
        total.append(((X - small_prep.mean_face_) ** 2).sum(axis=2).ravel())
    rms, spread = np.sqrt(np.concatenate(errs).mean()), np.sqrt(np.concatenate(total).mean())
    print(f"reconstruction RMS {rms:.3f} mm per marker vs {spread:.3f} mm motion about the mean")
    # Keeping 95 % of the variance leaves at most ~sqrt(5 %) of the RMS motion unexplained.
    assert rms <= np.sqrt(0.05) * spread * 1.05


def test_arrays_round_trip_through_npz_without_pickle(tmp_path, small_takes, small_prep) -> None:
    path = tmp_path / "prep.npz"
    np.savez(path, **small_prep.to_arrays())
    with np.load(path, allow_pickle=False) as data:
        back = Preprocessor.from_arrays(dict(data))
    tk = small_takes[3]
    np.testing.assert_array_equal(back.transform(tk.markers, tk.performer),
                                  small_prep.transform(tk.markers, tk.performer))
    assert back.performers_ == small_prep.performers_
    arrays = small_prep.to_arrays()
    del arrays["prep_offsets"]
    with pytest.raises(ModelFileError, match="prep_offsets"):
        Preprocessor.from_arrays(arrays)


def test_unseen_performer_uses_own_mean(small_takes) -> None:
    seen = [t for t in small_takes if t.performer != "P04"]
    prep = Preprocessor().fit(seen)
    new = [t for t in small_takes if t.performer == "P04"]
    X = prep.normalise_markers(new[0].markers, "P04")
    np.testing.assert_allclose(X.mean(axis=0), prep.mean_face_, atol=1e-9)
    with pytest.raises(InputError, match="P04"):
        prep.offset_for("P04")


def test_bad_marker_arrays(small_prep) -> None:
    with pytest.raises(InputError, match=r"\(T, 30, 3\)"):
        small_prep.transform(np.zeros((10, 29, 3)), "P01")
    bad = np.zeros((10, 30, 3))
    bad[3, 4] = np.nan
    with pytest.raises(InputError, match="NaN"):
        small_prep.transform(bad, "P01")
    with pytest.raises(RuntimeError, match="not fitted"):
        Preprocessor().inverse(np.zeros((2, 3)))
