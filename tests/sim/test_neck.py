"""Head-pose angles drive the MuJoCo rig's neck joints in the same sense (sign conventions)."""

from __future__ import annotations

import mujoco
import numpy as np

from nsa.motion.neck import NECK_SERVOS, with_neck
from nsa.prep.headpose import euler_from_rotation, rotation_from_euler
from sim.rig import HEAD_BODY, HEAD_FROM_MJ, FaceRig


def test_neck_joints_reproduce_the_head_pose(rng) -> None:
    rig = FaceRig.from_xml_path()
    m, d = rig.model, mujoco.MjData(rig.model)
    head = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, HEAD_BODY)
    P = np.eye(3)[HEAD_FROM_MJ]  # head-frame coordinates = P @ MuJoCo body coordinates

    def head_rotation(q: np.ndarray) -> np.ndarray:
        d.qpos[rig.qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        return d.xmat[head].reshape(3, 3).copy()

    R0 = head_rotation(rig.neutral)
    lim = np.asarray(rig.limits)
    for _ in range(20):
        pose = np.zeros((1, 6))
        pose[0, :3] = rng.uniform(-0.2, 0.2, 3)
        q = with_neck(rig.neutral[None], rig.servo_names, pose, lim, rig.neutral)[0]
        H = P @ (R0.T @ head_rotation(q)) @ P.T  # the head's rotation in its neutral axes
        assert np.allclose(H, rotation_from_euler(pose[0, :3]), atol=1e-9)
        assert np.allclose(euler_from_rotation(H), pose[0, :3], atol=1e-9)
    # a laugh (pitch back, negative) tilts the face up: the nose tip rises in the world
    d.qpos[rig.qpos_adr] = rig.neutral
    mujoco.mj_kinematics(m, d)
    nose = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "site_NT")
    z0 = d.site_xpos[nose][2]
    q = with_neck(rig.neutral[None], rig.servo_names, np.array([[-0.2, 0, 0, 0, 0, 0]]), lim, rig.neutral)[0]
    d.qpos[rig.qpos_adr] = q
    mujoco.mj_kinematics(m, d)
    assert d.site_xpos[nose][2] > z0 + 0.005
    # limits hold
    q = with_neck(rig.neutral[None], rig.servo_names, np.array([[-2.0, 2.0, -2.0, 0, 0, 0]]), lim, rig.neutral)[0]
    for k, name in enumerate(NECK_SERVOS):
        j = rig.servo_names.index(name)
        assert lim[j, 0] <= q[j] <= lim[j, 1]


def test_retarget_reads_head_motion_from_the_skull_and_drives_the_neck(small_retarget, face_rig) -> None:
    """Markers posed by a head motion (synthesis with [synth.plus] head): the neck servos get
    the motion's angles within the limits and the face servos what the unposed markers give;
    aligned markers (no head motion) leave the neck at neutral."""
    from nsa.prep.headpose import apply_head_pose

    ret = small_retarget
    q = face_rig.sample_poses(40, np.random.default_rng(3))
    face = ret.source_neutral_ + (face_rig.fk(q) - face_rig.neutral_sites())  # moving faces
    T = len(face)
    pose = np.zeros((T, 6))
    pose[:, 0] = -0.2 * np.sin(np.linspace(0, np.pi, T))  # a laugh's throw back
    pose[:, 1] = 0.1 * np.sin(np.linspace(0, 2 * np.pi, T))
    pose[:, 3:] = [1.0, -2.0, 3.0]
    posed = apply_head_pose(face, pose)
    still, moved = ret.markers_to_servos(face), ret.markers_to_servos(posed)
    names = list(ret.servo_names)
    neck = [names.index(n) for n in NECK_SERVOS]
    others = [i for i in range(len(names)) if i not in neck]
    assert np.abs(still[:, neck] - ret.neutral_q_[neck]).max() < 1e-6
    np.testing.assert_allclose(moved[:, neck[:2]], pose[:, :2] + ret.neutral_q_[neck[:2]], atol=1e-6)
    np.testing.assert_allclose(moved[:, others], still[:, others], atol=1e-6)
    lim = ret.limits_
    assert (moved >= lim[:, 0] - 1e-12).all() and (moved <= lim[:, 1] + 1e-12).all()
