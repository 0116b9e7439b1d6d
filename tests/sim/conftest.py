"""Fixtures for the sim tests: the compiled rig and a small fitted retarget (session-scoped:
the fit is the expensive part), and a skip when no offscreen GL backend works."""

from __future__ import annotations

import numpy as np
import pytest

import sim.gl  # noqa: F401 - the render tests need the GL backend chosen before mujoco loads
from sim.rig import FaceRig, fit_retarget

RETARGET_SEED = 7


@pytest.fixture(scope="session")
def face_rig() -> FaceRig:
    return FaceRig.from_xml_path()


@pytest.fixture(scope="session")
def small_retarget(face_rig: FaceRig):
    """A retarget fitted on 800 poses with a reduced validation grid (seed printed)."""
    print(f"[seed] small_retarget: {RETARGET_SEED}")
    return fit_retarget(face_rig, n_samples=800, seed=RETARGET_SEED, kernels=("thin_plate_spline", "cubic"),
                        smoothings=(0.0, 100.0), neighbors=(None,), variances=(0.9999,))


@pytest.fixture(scope="session")
def renderer_factory(face_rig: FaceRig):
    """FaceRenderer constructor, or a skip naming the reason when no GL backend works here."""
    from sim.errors import RenderError
    from sim.render import FaceRenderer

    try:
        FaceRenderer(face_rig, 64, 48).close()
    except RenderError as e:
        pytest.skip(f"no offscreen GL backend (EGL or OSMesa): {e}")
    return lambda **kw: FaceRenderer(face_rig, **kw)


@pytest.fixture
def smooth_poses(face_rig: FaceRig, rng: np.random.Generator):
    """A smooth trajectory (default 2 s at 60 fps) from neutral through random in-range face poses."""
    def make(n_frames: int = 120, n_keys: int = 5) -> np.ndarray:
        keys = face_rig.sample_poses(n_keys, rng)
        keys[0] = face_rig.neutral
        t_keys = np.linspace(0, 1, n_keys)
        t = np.linspace(0, 1, n_frames)
        q = np.stack([np.interp(t, t_keys, keys[:, j]) for j in range(keys.shape[1])], axis=1)
        return q
    return make
