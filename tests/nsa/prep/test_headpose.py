"""Head pose kept from alignment: recovered angles and translations, and the corpus's head gestures."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.corpus.face import pose_head, rotation
from nsa.markers import RIGID_MARKERS, indices
from nsa.prep.align import align_to_reference
from nsa.prep.headframe import CANONICAL_FACE
from nsa.prep.headpose import (apply_head_pose, euler_from_rotation, head_pose, rotation_from_euler,
                               rotation_to_pivot)

angles = st.tuples(st.floats(-1.2, 1.2), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))


@settings(max_examples=200, deadline=None)
@given(angles)
def test_euler_round_trip_and_generator_convention(a) -> None:
    R = rotation_from_euler(np.array(a))
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
    # the corpus generator's rotation(pitch, yaw, roll) is the same matrix
    assert np.allclose(R, rotation(*(np.array([v]) for v in a))[0], atol=1e-12)
    assert np.allclose(rotation_from_euler(euler_from_rotation(R)), R, atol=1e-9)


def test_recovers_head_motion_about_a_neck_pivot(rng) -> None:
    """Markers posed by known head angles about a neck pivot, placed anywhere in a capture volume:
    the pose relative to the first frames comes back within the noise (~1 mrad, ~0.3 mm)."""
    T = 120
    pose = np.zeros((T, 6))
    pose[12:, 0] = -0.25 * np.sin(np.linspace(0, np.pi, T - 12))  # head thrown back
    pose[12:, 1] = 0.1 * np.sin(np.linspace(0, 3 * np.pi, T - 12))
    pose[12:, 2] = 0.05 * np.linspace(0, 1, T - 12)
    pose[:, 3:] = rng.normal(0, 2.0, 3) * np.linspace(0, 1, T)[:, None]
    pose[:12] = 0.0
    pivot = np.array([0.0, -110.0, -60.0])
    face = np.repeat(CANONICAL_FACE[None], T, 0) + rng.normal(0, 0.05, (T, 30, 3))
    lab = pose_head(face, pivot, pose[:, 0], pose[:, 1], pose[:, 2], pose[:, 3:])
    place = rng.uniform(-0.5, 0.5, 3)
    lab = pose_head(lab, np.zeros(3), *(np.full(T, v) for v in place), np.tile([100.0, 1600.0, -50.0], (T, 1)))
    aligned, sim = align_to_reference(lab, CANONICAL_FACE[indices(RIGID_MARKERS)], indices(RIGID_MARKERS),
                                      scale="none")
    got = head_pose(sim.R, sim.t, fps=60)
    err = got[:, :3] - pose[:, :3]  # 0.05 mm marker noise on a ~100 mm skull: ~1 mrad per frame
    assert np.abs(err).max() < 5e-3 and np.sqrt((err ** 2).mean()) < 2e-3
    # translation of the head-frame origin = rotation about the pivot + the shift
    terr = rotation_to_pivot(got, pivot) - pose[:, 3:]  # the rotation noise times a ~125 mm lever
    assert np.abs(terr).max() < 1.0 and np.sqrt((terr ** 2).mean()) < 0.4
    # putting the pose back onto the aligned markers reproduces the motion in the neutral frame
    back = apply_head_pose(aligned, got)
    moved = pose_head(face, pivot, pose[:, 0], pose[:, 1], pose[:, 2], pose[:, 3:])
    assert np.sqrt(((back - moved) ** 2).sum(-1).mean()) < 0.3


def test_corpus_laughs_throw_the_head_back_and_sneezes_forward(small_takes, small_prep) -> None:
    """The gestures the corpus scripts (docs/CORPUS.md) come out of its captures with their signs."""
    for tk in small_takes:
        _, sim = small_prep.align(tk.markers)
        pitch = head_pose(sim.R, sim.t, tk.fps)[:, 0]
        if tk.action == "laugh":
            assert pitch.min() < -0.05, (tk.take_id, pitch.min())
        if tk.action == "sneeze":
            assert pitch.max() > 0.08, (tk.take_id, pitch.max())
        assert np.abs(pitch[:6]).max() < 0.03  # the neutral head is the take's start
