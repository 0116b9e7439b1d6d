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
