"""mypy holds the fakes to the Protocols of what they stand in for (robot.dynamixel.sdk,
robot.dynamixel.bus.Bus, robot.backend.Backend): a missing or retyped member fails here."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

PROBE = '''
from robot.backend import Backend
from robot.dynamixel.backend import DynamixelBackend
from robot.dynamixel.bus import Bus, DynamixelBus
from robot.dynamixel.sdk import Serial
from robot.simulated.fakebus import FakeBus
from robot.simulated.fakeport import FakeSerial
from robot.simulated.mock import MockBackend


def serial(s: FakeSerial) -> Serial:
    return s


def fake_bus(b: FakeBus) -> Bus:
    return b


def sdk_bus(b: DynamixelBus) -> Bus:
    return b


def dynamixel(b: DynamixelBackend) -> Backend:
    return b


def mock(b: MockBackend) -> Backend:
    return b
'''


def test_the_fakes_meet_the_protocols_of_what_they_stand_in_for(tmp_path) -> None:
    pytest.importorskip("mypy")
    probe = tmp_path / "probe.py"
    probe.write_text(PROBE)
    r = subprocess.run([sys.executable, "-m", "mypy", "--ignore-missing-imports", "--follow-imports=silent",
                        "--no-error-summary", "--cache-dir", str(tmp_path / "mypy_cache"), str(probe)],
                       capture_output=True, text=True, timeout=300, cwd=Path(__file__).resolve().parents[2])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
