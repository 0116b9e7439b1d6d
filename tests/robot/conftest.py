"""Fixtures for the robot tests: the project rig, a manual clock, and small rigs built in code."""

from __future__ import annotations

import pytest

from robot.config import RigConfig, load_rig


class ManualClock:
    """A clock the test advances by hand; ``sleep`` advances it too (for easing loops)."""

    def __init__(self, t: float = 0.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += dt


@pytest.fixture(scope="session")
def rig() -> RigConfig:
    return load_rig()


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock()
