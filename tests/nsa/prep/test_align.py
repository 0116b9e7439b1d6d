"""Umeyama alignment: exact recovery of known transforms, and head motion removed on the corpus."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from nsa.errors import InputError
from nsa.markers import RIGID_MARKERS, indices
from nsa.prep.align import (align_to_reference, apply_similarity, head_motion_spread, residual_rms,
                            umeyama, umeyama_batch)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(3, 40), scale=st.floats(0.2, 5.0),
       shift=st.floats(-2000, 2000))
def test_umeyama_recovers_random_similarity(seed: int, n: int, scale: float, shift: float) -> None:
    rng = np.random.default_rng(seed)
    src = rng.normal(0, 50, (n, 3))
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(0, 1, 3) * shift
    dst = scale * src @ R.T + t
    s_hat, R_hat, t_hat = umeyama(src, dst)
    np.testing.assert_allclose(s_hat, scale, rtol=1e-6)
    np.testing.assert_allclose(R_hat, R, atol=1e-6)
    np.testing.assert_allclose(t_hat, t, atol=1e-6 * max(1.0, abs(shift)))
    assert np.linalg.det(R_hat) == pytest.approx(1.0, abs=1e-9)
    res = residual_rms(src[None], dst[None], np.array([s_hat]), R_hat[None], t_hat[None])
    assert res[0] < 1e-6


def test_umeyama_never_returns_a_reflection(rng: np.random.Generator) -> None:
    src = rng.normal(0, 30, (10, 3))
    dst = src * np.array([-1.0, 1.0, 1.0])  # a mirror image: best proper rotation, not the mirror
    _, R, _ = umeyama(src, dst)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_batch_matches_single(rng: np.random.Generator) -> None:
    src = rng.normal(0, 30, (7, 6, 3))
    dst = rng.normal(0, 30, (6, 3))
    s, R, t = umeyama_batch(src, dst)
    for i in range(7):
        si, Ri, ti = umeyama(src[i], dst)
        np.testing.assert_allclose([s[i]], [si], rtol=1e-12)
        np.testing.assert_allclose(R[i], Ri, atol=1e-12)
        np.testing.assert_allclose(t[i], ti, atol=1e-9)


def test_degenerate_points_are_an_input_error() -> None:
    with pytest.raises(InputError, match="NaN"):
        umeyama(np.full((5, 3), np.nan), np.zeros((5, 3)))
    with pytest.raises(InputError, match="one place"):
        umeyama(np.ones((5, 3)), np.zeros((5, 3)))


def test_take_scale_fits_one_scale_and_still_removes_pose(rng: np.random.Generator) -> None:
    ref = rng.normal(0, 40, (30, 3))
    T = 50
    R = Rotation.random(T, random_state=3).as_matrix()
    frames = apply_similarity(np.broadcast_to(ref, (T, 30, 3)), np.full(T, 1.3), R, rng.normal(0, 100, (T, 3)))
    rigid = indices(RIGID_MARKERS)
    for mode in ("frame", "take", "none"):
        out, sim = align_to_reference(frames, ref[rigid], rigid, scale=mode)
        if mode != "none":
            np.testing.assert_allclose(out, np.broadcast_to(ref, out.shape), atol=1e-6)
            np.testing.assert_allclose(sim.scale, 1 / 1.3, rtol=1e-9)
    with pytest.raises(InputError, match="scale"):
        align_to_reference(frames, ref[rigid], rigid, scale="bogus")


def test_alignment_removes_corpus_head_motion(small_takes, small_prep) -> None:
    """Skull markers wander by tens of mm in the capture volume; after alignment what is left is
    the capture noise (0.3 mm RMS per marker) plus nothing the head did."""
    rigid = indices(RIGID_MARKERS)
    rows = []
    for tk in small_takes:
        aligned, sim = small_prep.align(tk.markers)
        before, after = head_motion_spread(tk.markers, rigid), head_motion_spread(aligned, rigid)
        rows.append((tk.take_id, before, after, float(np.median(sim.residual_mm))))
    for take_id, before, after, res in rows:
        print(f"{take_id}: rigid-marker spread {before:.2f} mm -> {after:.3f} mm, residual {res:.3f} mm")
    befores = np.array([r[1] for r in rows])
    afters = np.array([r[2] for r in rows])
    assert np.median(befores) > 5.0  # the corpus does move the head
    assert afters.max() < 0.45, "aligned skull markers should only carry the capture noise"
    assert (befores / afters).min() > 10
