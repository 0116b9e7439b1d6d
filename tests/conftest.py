"""Shared test fixtures: seeded generators (seed printed) and the real-data folder (skips if absent)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

from nsa.paths import shared_data_dir

os.environ.setdefault("MUJOCO_GL", "egl")
# The user config folder (active speaker profile, calibration of the shipped rig) of the person
# running the tests must not change what `nsa live`/`nsa replay` do in them.
os.environ.setdefault("NSA_CONFIG", tempfile.mkdtemp(prefix="nsa-test-config-"))


@pytest.fixture
def seed(request: pytest.FixtureRequest) -> int:
    """A fixed seed per test (stable across runs), printed so a failure can be replayed."""
    value = 12345
    print(f"[seed] {request.node.nodeid}: {value}")
    return value


@pytest.fixture
def rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data, or a skip with the reason when a fresh clone does not have it."""
    path = shared_data_dir()
    if not path.is_dir():
        pytest.skip(f"real recordings not present at {path} (../shared/data); see its README")
    return path
