"""nsa.retarget: recovers held-out rig poses, the warp absorbs a performer's frame and size,
inexpressible markers are found and down-weighted, outputs respect limits, files round-trip."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nsa.errors import InputError, ModelFileError
from tests.nsa.io.test_arrayfile import rewrite_arrayfile
from nsa.markers import MARKER_INDEX, MARKER_NAMES, indices
from nsa.retarget import Retarget, estimate_neutral
from scipy.spatial.transform import Rotation


def _rot(seed: int) -> np.ndarray:
    return Rotation.random(random_state=seed).as_matrix()


def test_recovers_held_out_rig_poses(face_rig, small_retarget, rng) -> None:
    q = face_rig.sample_poses(300, rng)  # the fixture was fitted with another seed: held out
    # The fixture's source is the canonical face; rig-space markers go in with space="rig".
    q_hat = small_retarget.markers_to_servos(face_rig.fk(q), space="rig")
    act = small_retarget.active_
    err = np.abs(q_hat - q)[:, act]
    med, p95 = float(np.median(err)), float(np.percentile(err, 95))
    base = float(np.median(np.abs(q - face_rig.neutral)[:, act]))  # always answering neutral
    print(f"held-out joint error: median {med:.5f} rad, p95 {p95:.5f} rad (neutral baseline median {base:.4f})")
    assert med < 0.003 and p95 < 0.02
    assert med < base / 20
    neck = [i for i, n in enumerate(small_retarget.servo_names) if n.startswith("neck_")]
    assert not act[neck].any()
    np.testing.assert_array_equal(q_hat[:, neck], np.broadcast_to(face_rig.neutral[neck], (300, 3)))
    assert set(small_retarget.summary()["markers_rig_cannot_move"]) == {
        "FH_L", "FH_C", "FH_R", "NB", "NT", "LID_LO_L", "LID_LO_R"}


def test_warp_absorbs_a_performer_frame_and_size(face_rig, small_retarget, rng) -> None:
    """A performer whose face is the rig's, rotated, scaled 1.15 and moved: the TPS warp's
    affine part undoes it exactly, so retargeting their markers gives the rig's own answer."""
    s, R, t = 1.15, _rot(3), np.array([10.0, -40.0, 25.0])
    to_perf = lambda x: s * x @ R.T + t  # noqa: E731
    perf = small_retarget.with_source(to_perf(face_rig.neutral_sites()))
    q = face_rig.sample_poses(50, rng)
    rig_markers = face_rig.fk(q)
    np.testing.assert_allclose(perf.warp(to_perf(rig_markers)), rig_markers, atol=1e-6)
    np.testing.assert_allclose(perf.markers_to_servos(to_perf(rig_markers)),
                               small_retarget.markers_to_servos(rig_markers, space="rig"), atol=1e-7)
    np.testing.assert_allclose(perf.warp(to_perf(face_rig.neutral_sites())), face_rig.neutral_sites(), atol=1e-9)


@settings(max_examples=25, derandomize=True, deadline=None)
@given(arrays(np.float64, (3, 30, 3), elements=st.floats(-60, 60)))
def test_outputs_stay_inside_limits_for_any_input(small_retarget, disp) -> None:
    q = small_retarget.markers_to_servos(small_retarget.source_neutral_ + disp)
    lo, hi = small_retarget.limits_[:, 0], small_retarget.limits_[:, 1]
    assert np.isfinite(q).all() and np.all(q >= lo) and np.all(q <= hi)


def test_pure_fit_on_an_analytic_rig(rng) -> None:
    """No simulator: a 3-servo 'rig' whose markers move linearly plus a little curvature."""
    base = rng.normal(scale=40.0, size=(30, 3))
    dirs = rng.normal(size=(3, 30, 3)) * (rng.random((3, 30, 1)) < 0.3)
    fk = lambda q: base + np.einsum("k,kmd->md", q, dirs) * 10 + 3 * np.einsum("k,kmd->md", q ** 2, dirs)  # noqa
    lim = np.array([[-0.5, 0.5]] * 3)
    qs = rng.uniform(-0.5, 0.5, size=(400, 3))
    ret = Retarget(kernels=("thin_plate_spline",), smoothings=(0.0,), neighbors=(None,), seed=1).fit(
        ["a", "b", "c"], lim, np.zeros(3), base, qs, np.stack([fk(q) for q in qs]))
    test_q = rng.uniform(-0.45, 0.45, size=(50, 3))
    got = ret.markers_to_servos(np.stack([fk(q) for q in test_q]), space="rig")
    err = np.abs(got - test_q)
    assert np.median(err) < 5e-4 and err.max() < 5e-3
    assert ret.servo_names == ("a", "b", "c")


def test_inexpressible_marker_is_found_and_down_weighted(face_rig, rng) -> None:
    """A performer whose NL_L also rises and falls on its own (a nose wrinkle the rig lacks: on the
    rig only the cheek servo lifts NL_L, and it lifts CHK_L with it)."""
    from sim.rig import fit_retarget

    q = face_rig.sample_poses(200, rng)
    frames = face_rig.fk(q)
    frames[:, MARKER_INDEX["NL_L"], 1] += rng.normal(scale=4.0, size=len(q))
    hyper = dict(kernels=("cubic",), smoothings=(100.0,), neighbors=(None,), variances=(0.9999,))
    plain = fit_retarget(face_rig, n_samples=600, seed=2, source_neutral=face_rig.neutral_sites(), **hyper)
    aware = fit_retarget(face_rig, n_samples=600, seed=2, source_neutral=face_rig.neutral_sites(),
                         source_frames=frames, **hyper)
    rows = {r["marker"]: r for r in aware.marker_report()}
    print({n: (round(r["weight"], 3), r["residual_mm"] and round(r["residual_mm"], 2)) for n, r in rows.items()})
    assert rows["NL_L"]["follows"] is False and rows["NL_L"]["weight"] < 0.5
    assert all(rows[n]["follows"] for n in ("UL_C", "LL_C", "MC_L", "MC_R", "CHIN", "BR_IN_L", "LID_UP_R"))
    assert rows["NT"]["weight"] == 0.0
    # Down-weighting keeps the wrinkle out of the other servos: held-out joint error drops.
    q_test = face_rig.sample_poses(200, rng)
    test = face_rig.fk(q_test)
    test[:, MARKER_INDEX["NL_L"], 1] += rng.normal(scale=4.0, size=len(q_test))
    act = aware.active_
    e_plain = np.abs(plain.markers_to_servos(test) - q_test)[:, act].mean()
    e_aware = np.abs(aware.markers_to_servos(test) - q_test)[:, act].mean()
    print(f"mean joint error: plain {e_plain:.5f} rad, down-weighted {e_aware:.5f} rad")
    assert e_aware < 0.8 * e_plain


def test_refine_reduces_the_marker_residual(face_rig, small_retarget, rng) -> None:
    q = face_rig.sample_poses(5, rng)
    noisy = face_rig.fk(q) + rng.normal(scale=1.0, size=(5, 30, 3))
    w = small_retarget.weights_[None, :, None]
    before = small_retarget.markers_to_servos(noisy, space="rig")
    after = small_retarget.refine(noisy, face_rig.fk, space="rig")
    r = lambda qq: float((((face_rig.fk(qq) - noisy) * w) ** 2).sum())  # noqa: E731
    assert r(after) < r(before)
    lo, hi = small_retarget.limits_[:, 0], small_retarget.limits_[:, 1]
    assert np.all(after >= lo) and np.all(after <= hi)


def test_save_load_round_trip_and_damaged_files(small_retarget, tmp_path: Path, face_rig, rng) -> None:
    path = small_retarget.save(tmp_path / "ret")
    assert path == tmp_path / "ret.npz" and [p.name for p in tmp_path.iterdir()] == ["ret.npz"]
    loaded = Retarget.load(tmp_path / "ret.npz")
    x = face_rig.fk(face_rig.sample_poses(20, rng))
    np.testing.assert_allclose(loaded.markers_to_servos(x, space="rig"),
                               small_retarget.markers_to_servos(x, space="rig"), rtol=0, atol=1e-10)
    assert loaded.servo_names == small_retarget.servo_names
    assert loaded.summary() == json.loads(json.dumps(small_retarget.summary()))
    with np.load(path, allow_pickle=False):
        pass  # no pickled objects inside

    raw = path.read_bytes()
    path.write_bytes(raw[:-100])
    with pytest.raises(ModelFileError, match="ret.npz: not a readable retarget file"):
        Retarget.load(path)
    path.write_bytes(raw)

    def rewrite(edit_meta=None, edit_arrays=None, redigest=True) -> None:
        rewrite_arrayfile(path, edit_meta, edit_arrays, redigest)

    rewrite(lambda m: m.update(format_version=1))
    with pytest.raises(ModelFileError, match="format_version"):
        Retarget.load(path)
    path.write_bytes(raw)
    rewrite(lambda m: m.update(format="nsa-bank"))
    with pytest.raises(ModelFileError, match="expected a nsa-retarget file"):
        Retarget.load(path)
    path.write_bytes(raw)
    rewrite(lambda m: m.pop("kernel"))
    with pytest.raises(ModelFileError, match="malformed metadata"):
        Retarget.load(path)
    path.write_bytes(raw)
    rewrite(lambda m: m.update(kernel=m["kernel"] + "x"), redigest=False)
    with pytest.raises(ModelFileError, match="digest"):
        Retarget.load(path)
    path.write_bytes(raw)
    rewrite(edit_arrays=lambda a: a.update(limits=a["limits"] * 2))
    with pytest.raises(ModelFileError, match="limits: array contents do not match"):
        Retarget.load(path)
    path.unlink()
    with pytest.raises(ModelFileError, match="no such retarget file"):
        Retarget.load(path)


def test_bad_input_names_the_field(small_retarget) -> None:
    with pytest.raises(InputError, match=r"markers: expected markers of shape \(T, 30, 3\)"):
        small_retarget.markers_to_servos(np.zeros((10, 29, 3)))
    bad = np.repeat(small_retarget.source_neutral_[None], 2, axis=0)
    bad[1, MARKER_INDEX["CHIN"], 2] = np.nan
    with pytest.raises(InputError, match="non-finite values in markers CHIN"):
        small_retarget.markers_to_servos(bad)
    with pytest.raises(InputError, match="kernels"):
        Retarget(kernels=("gaussian",)).fit(["a"], [[0, 1]], [0], np.zeros((30, 3)),
                                            np.zeros((60, 1)), np.zeros((60, 30, 3)))
    with pytest.raises(InputError, match="not fitted"):
        Retarget().markers_to_servos(np.zeros((30, 3)))


def test_estimate_neutral_ignores_brief_expressions(face_rig, rng) -> None:
    n = face_rig.neutral.copy()
    q = np.repeat(n[None], 100, axis=0)
    q[:30, face_rig.servo_names.index("jaw")] = 0.4  # 30 % of the take with the mouth open
    frames = face_rig.fk(q) + rng.normal(scale=0.3, size=(100, 30, 3))
    err = np.linalg.norm(estimate_neutral(frames) - face_rig.neutral_sites(), axis=1)
    assert err[indices(["CHIN", "LL_C"])].max() < 1.0
    assert len(MARKER_NAMES) == len(err)
