"""The MJCF rig: compiles, steps without warnings, agrees with config/rig.toml, FK matches the
simulation at rest, its marker sites sit where a face's markers do, and its skin is bound to the
bodies so that the lips part, the lids close over the eyes and the brows and cheeks move."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from nsa.markers import MARKER_INDEX, MARKER_NAMES
from nsa.paths import DEFAULT_RIG
from robot.config import load_rig
from sim.backend import SimBackend
from sim.errors import RigModelError
from sim.rig import SCENE_XML, FaceRig


def _warnings(d: mujoco.MjData) -> dict[str, int]:
    return {mujoco.mjtWarning(i).name: w.number for i, w in enumerate(d.warning) if w.number}


def test_compile_and_step_random_controls_without_warnings(face_rig: FaceRig, rng: np.random.Generator) -> None:
    m = face_rig.model
    d = mujoco.MjData(m)
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    for _ in range(20):  # a new in-range random control every 0.1 s, 2 s in all
        d.ctrl[:] = rng.uniform(lo, hi)
        for _ in range(50):
            mujoco.mj_step(m, d)
            assert d.ncon == 0, "parts touched that the design does not let touch"
    assert not _warnings(d), f"MuJoCo warnings: {_warnings(d)}"
    assert np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
    # Joints stay inside their ranges (position actuators inside ctrlrange, small overshoot only).
    jr = m.jnt_range[face_rig.joint_ids]
    q = d.qpos[face_rig.qpos_adr]
    assert np.all(q >= jr[:, 0] - 0.01) and np.all(q <= jr[:, 1] + 0.01)


def test_every_element_is_named(face_rig: FaceRig) -> None:
    m = face_rig.model
    kinds = {"body": (m.nbody, m.body), "joint": (m.njnt, m.joint), "geom": (m.ngeom, m.geom),
             "site": (m.nsite, m.site), "actuator": (m.nu, m.actuator), "camera": (m.ncam, m.camera),
             "light": (m.nlight, m.light), "material": (m.nmat, m.material), "mesh": (m.nmesh, m.mesh),
             "skin": (m.nskin, m.skin), "texture": (m.ntex, m.texture)}
    unnamed = [f"{k}[{i}]" for k, (n, get) in kinds.items() for i in range(n)
               if not get(i).name and not (k == "body" and i == 0)]
    assert not unnamed


def test_every_servo_has_joint_and_actuator_with_matching_limits(face_rig: FaceRig) -> None:
    m, cfg = face_rig.model, load_rig(DEFAULT_RIG)
    assert m.nu == len(cfg.servos)
    for s in cfg.servos:
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, s.joint)
        aid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, s.name)
        assert jid >= 0 and aid >= 0, s.name
        assert m.actuator_trnid[aid, 0] == jid
        np.testing.assert_allclose(m.jnt_range[jid], (s.min, s.max), atol=1e-12)
        np.testing.assert_allclose(m.actuator_ctrlrange[aid], (s.min, s.max), atol=1e-12)
        assert m.actuator_forcerange[aid, 1] > 0  # a servo has a torque limit


def test_config_mismatch_is_a_clear_error(tmp_path: Path) -> None:
    text = DEFAULT_RIG.read_text().replace('joint = "jaw"\nmin = 0.0\nmax = 0.45',
                                           'joint = "jaw"\nmin = 0.0\nmax = 0.60')
    assert text != DEFAULT_RIG.read_text()
    bad = tmp_path / "rig.toml"
    bad.write_text(text)
    with pytest.raises(RigModelError, match=r"servo 'jaw': joint range \(0, 0.45\) != rig file \(0, 0.6\); "
                                            r"servo 'jaw': actuator ctrlrange \(0, 0.45\) != rig file \(0, 0.6\)"):
        FaceRig.from_xml_path(SCENE_XML, bad)  # numbers as written, not np.float64(0.45)
    bad.write_text(DEFAULT_RIG.read_text().replace('joint = "neck_pitch"', 'joint = "neck_tilt"'))
    with pytest.raises(RigModelError, match="no joint 'neck_tilt'"):
        FaceRig.from_xml_path(SCENE_XML, bad)


def test_marker_sites_sit_on_a_human_face(face_rig: FaceRig) -> None:
    x = face_rig.neutral_sites()
    assert [face_rig.model.site(i).name for i in face_rig.site_ids] == [f"site_{n}" for n in MARKER_NAMES]
    at = lambda n: x[MARKER_INDEX[n]]  # noqa: E731
    # Head frame: x to the performer's left, y up, z out of the face.
    assert at("MC_L")[0] > 15 and at("MC_R")[0] < -15
    assert at("FH_C")[1] > at("NB")[1] > at("UL_C")[1] > at("LL_C")[1] > at("CHIN")[1]
    assert at("NT")[2] > at("NB")[2]
    # Human proportions (mm): eyes ~64 apart, mouth ~50 wide, nasion to chin ~100-130.
    assert 55 < at("LID_UP_L")[0] - at("LID_UP_R")[0] < 75
    assert 40 < at("MC_L")[0] - at("MC_R")[0] < 60
    assert 90 < at("NB")[1] - at("CHIN")[1] < 130
    # Left-right symmetric at neutral: each _L marker mirrors its _R twin, mid-line markers at x = 0.
    mirror = [MARKER_INDEX[n[:-1] + {"L": "R", "R": "L"}[n[-1]]] if n[-2:] in ("_L", "_R") else MARKER_INDEX[n]
              for n in MARKER_NAMES]
    np.testing.assert_allclose(x[:, 0], -x[mirror, 0], atol=1e-9)
    np.testing.assert_allclose(x[:, 1:], x[mirror, 1:], atol=1e-9)


def test_fk_agrees_with_stepped_simulation_at_rest(face_rig: FaceRig, rng: np.random.Generator) -> None:
    with SimBackend() as b:
        b.enable_torque()
        b.advance(1.0)
        np.testing.assert_allclose(b.sites(), face_rig.neutral_sites(), atol=0.05)
        for q in face_rig.sample_poses(3, rng):
            b.goal[:] = q
            b.advance(1.5)  # the profile moves at <= max_speed, then the position loop settles
            err = np.linalg.norm(b.sites() - face_rig.fk(q), axis=1)
            assert err.max() < 0.1, f"max site error at rest {err.max():.3f} mm"


def test_fk_batch_equals_single_and_moves_only_the_right_markers(face_rig: FaceRig) -> None:
    q0 = face_rig.neutral.copy()
    q = np.repeat(q0[None], 2, axis=0)
    jaw = face_rig.servo_names.index("jaw")
    q[1, jaw] = 0.4
    batch = face_rig.fk(q)
    np.testing.assert_allclose(batch[0], face_rig.fk(q0), atol=0)
    moved = np.linalg.norm(batch[1] - batch[0], axis=1) > 1e-6
    assert {MARKER_NAMES[i] for i in np.flatnonzero(moved)} == {"CHIN", "JAW_L", "JAW_R", "LL_C", "LL_L", "LL_R"}
    assert batch[1][MARKER_INDEX["CHIN"], 1] < batch[0][MARKER_INDEX["CHIN"], 1] - 15  # chin drops > 15 mm


def test_lip_constraint_matches_the_rigs_geometry(face_rig: FaceRig, rng: np.random.Generator) -> None:
    """config/rig.toml's lips_no_crossing keeps the lip pads (6 mm capsules, touching at a 12 mm
    gap) apart, and does not forbid open-mouth poses: checked on the kinematics, not assumed."""
    cfg = face_rig.config
    lips = next(c for c in cfg.constraints if c.name == "lips_no_crossing")
    names = face_rig.servo_names
    lim = np.array([[s.min, s.max] for s in cfg.servos])
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(1500, len(names)))
    q[:750, names.index("jaw")] = rng.uniform(0.0, 0.05, 750)  # near-closed jaws, where lips meet
    gap = np.array([s[MARKER_INDEX["UL_C"], 1] - s[MARKER_INDEX["LL_C"], 1] for s in map(face_rig.fk, q)])
    margin = sum(c * q[:, names.index(n)] for n, c in lips.terms.items()) - lips.min
    print(f"[lips] {np.mean(margin < 0):.1%} of uniform poses refused; gap range {gap.min():.1f}..{gap.max():.1f} mm")
    # Allowed poses keep the pads apart (up to the linear fit's error) ...
    assert gap[margin >= 0].min() >= 12.0 - 0.5
    # ... and the refused ones are the closing ones, not open mouths wrongly clipped.
    assert np.percentile(gap[margin < -0.02], 95) < 12.0
    assert np.mean(gap[margin >= 0.05] > 12.0) == 1.0


# --- the skin ------------------------------------------------------------------------------------
def _skin_vertices(m: mujoco.MjModel, q_by_name: dict[str, float], rig: FaceRig) -> np.ndarray:
    """World positions (V, 3) m of the face skin's vertices in a pose (MuJoCo's own skinning)."""
    d = mujoco.MjData(m)
    q = rig.neutral.copy()
    for name, v in q_by_name.items():
        q[rig.servo_names.index(name)] = v
    d.qpos[rig.qpos_adr] = q
    mujoco.mj_kinematics(m, d)
    scn = mujoco.MjvScene(m, maxgeom=1000)
    mujoco.mjv_updateScene(m, d, mujoco.MjvOption(), None, mujoco.MjvCamera(), mujoco.mjtCatBit.mjCAT_ALL, scn)
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SKIN, "face_skin")
    a, n = scn.skinvertadr[sid], scn.skinvertnum[sid]
    return scn.skinvert[3 * a:3 * (a + n)].reshape(-1, 3).astype(np.float64)


def _bone_weights(m: mujoco.MjModel, sid: int) -> dict[str, np.ndarray]:
    nv = m.skin_vertnum[sid]
    out = {}
    for b in range(m.skin_boneadr[sid], m.skin_boneadr[sid] + m.skin_bonenum[sid]):
        w = np.zeros(nv)
        a, n = m.skin_bonevertadr[b], m.skin_bonevertnum[b]
        w[m.skin_bonevertid[a:a + n]] = m.skin_bonevertweight[a:a + n]
        out[m.body(m.skin_bonebodyid[b]).name] = w
    return out


def test_skin_is_bound_at_the_rest_pose_with_weights_summing_to_one(face_rig: FaceRig) -> None:
    m = face_rig.model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)  # qpos0: the pose the generator bound the skin in
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SKIN, "face_skin")
    for b in range(m.skin_boneadr[sid], m.skin_boneadr[sid] + m.skin_bonenum[sid]):
        body = m.skin_bonebodyid[b]
        np.testing.assert_allclose(m.skin_bonebindpos[b], d.xpos[body], atol=1e-6, err_msg=m.body(body).name)
        np.testing.assert_allclose(m.skin_bonebindquat[b], d.xquat[body], atol=1e-9)
    w = _bone_weights(m, sid)
    np.testing.assert_allclose(sum(w.values()), 1.0, atol=2e-3)  # weights printed with 4 decimals
    servo_bodies = {"jaw", "upper_lip", "lower_lip", "corner_l", "corner_r", "cheek_l", "cheek_r",
                    "brow_inner_l", "brow_outer_l", "brow_inner_r", "brow_outer_r"}
    assert servo_bodies <= set(w), f"bodies without skin: {servo_bodies - set(w)}"
    assert {"skull", "pedestal"} <= set(w)


def test_lips_part_when_the_jaw_opens(face_rig: FaceRig) -> None:
    """The mouth line is split: pairs of vertices at one rest position, one on each lip. They meet
    at neutral and part by the jaw's travel when it opens."""
    m = face_rig.model
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SKIN, "face_skin")
    rest = m.skin_vert[m.skin_vertadr[sid]:m.skin_vertadr[sid] + m.skin_vertnum[sid]]
    _, first, inverse, counts = np.unique(rest.round(7), axis=0, return_index=True, return_inverse=True,
                                          return_counts=True)
    pairs = [(first[g], np.flatnonzero(inverse.ravel() == g)[1]) for g in np.flatnonzero(counts == 2)]
    pairs = [p for p in pairs if rest[p[0], 0] > 0.05]  # the face (the other seam runs down the back)
    assert len(pairs) > 10, "the mouth line is not split"
    centre = min(pairs, key=lambda p: abs(rest[p[0], 1]))
    w = _bone_weights(m, sid)
    upper, lower = sorted(centre, key=lambda v: w["lower_lip"][v])
    assert w["upper_lip"][upper] > 0.9 and w["lower_lip"][lower] > 0.9
    shut = _skin_vertices(m, {}, face_rig)
    gap_shut = shut[upper, 2] - shut[lower, 2]
    opened = _skin_vertices(m, {"jaw": 0.4}, face_rig)
    gap_open = opened[upper, 2] - opened[lower, 2]
    print(f"lip gap at the mouth's centre: {gap_shut * 1e3:.1f} mm shut, {gap_open * 1e3:.1f} mm with the jaw at 0.4")
    assert abs(gap_shut) < 0.002 and gap_open > 0.020


@pytest.mark.parametrize("servo, value, near, axis, at_least_mm", [
    ("brow_inner_l", 0.4, "BR_IN_L", 2, 6.0),    # brows rise
    ("brow_outer_r", 0.4, "BR_OUT_R", 2, 4.0),
    ("cheek_l", 0.4, "CHK_L", 2, 4.0),           # cheeks rise ...
    ("corner_r_raise", 0.4, "MC_R", 2, 5.0),     # the corners of the mouth go up
    ("corner_l_pull", 0.45, "MC_L", 1, 3.0),     # ... and out
])
def test_skin_moves_with_its_servo(face_rig: FaceRig, servo: str, value: float, near: str, axis: int,
                                   at_least_mm: float) -> None:
    m = face_rig.model
    site = m.site(f"site_{near}")
    d = mujoco.MjData(m)
    d.qpos[face_rig.qpos_adr] = face_rig.neutral
    mujoco.mj_kinematics(m, d)
    base = _skin_vertices(m, {}, face_rig)
    nearest = np.argsort(np.linalg.norm(base - d.site_xpos[site.id], axis=1))[:10]
    moved = _skin_vertices(m, {servo: value}, face_rig)[nearest] - base[nearest]
    sign = -1.0 if axis == 1 and near.endswith("_R") else 1.0
    got = sign * moved[:, axis].mean() * 1e3
    print(f"{servo}={value}: skin near {near} moves {got:.1f} mm along axis {axis}")
    assert got > at_least_mm
