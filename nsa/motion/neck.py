"""Head pose -> neck servos: the rig's neck is three rotary joints in the order of the head-pose
angles (yaw, then pitch, then roll: ``Ry(yaw) Rx(pitch) Rz(roll)`` in head axes, the MJCF's chain
neck_yaw -> neck_pitch -> neck_roll), so each angle drives its joint directly, in the same sense
(checked against the MuJoCo rig in tests/sim/test_neck.py). Translations are left out: a neck of
rotary joints meeting at a pivot cannot translate the head.
"""

from __future__ import annotations

import numpy as np

from nsa.errors import InputError

#: Servo name driven by each head-pose angle (columns 0-2 of ``nsa.prep.headpose``).
NECK_SERVOS = ("neck_pitch", "neck_yaw", "neck_roll")


def with_neck(targets: np.ndarray, servo_names: tuple[str, ...] | list[str], pose: np.ndarray,
              limits: np.ndarray, neutral: np.ndarray) -> np.ndarray:
    """Servo targets (T, n) with the neck columns set from head pose (T, >=3) rad, relative to
    each neck servo's neutral and clipped to its limits (n, 2). Servos the rig lacks are skipped."""
    q = np.array(targets, dtype=np.float64, copy=True)
    pose = np.asarray(pose, dtype=np.float64)
    if q.ndim != 2 or pose.ndim != 2 or len(pose) != len(q) or pose.shape[1] < 3:
        raise InputError(f"expected targets (T, n) and head pose (T, >=3), got {q.shape} and {pose.shape}",
                         field="pose")
    names = list(servo_names)
    lim = np.asarray(limits, dtype=np.float64)
    for k, name in enumerate(NECK_SERVOS):
        if name in names:
            j = names.index(name)
            q[:, j] = np.clip(neutral[j] + pose[:, k], lim[j, 0], lim[j, 1])
    return q
