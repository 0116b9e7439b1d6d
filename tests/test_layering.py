"""The dependency rules of DESIGN.md: the core imports no hardware, simulator or audio-device
library at module level; robot never imports sim or mujoco."""

from __future__ import annotations

import pkgutil
import subprocess
import sys

import pytest

import nsa
import robot

FORBIDDEN_IN_CORE = ("robot", "sim", "mujoco", "dynamixel_sdk", "sounddevice", "serial")
FORBIDDEN_IN_ROBOT = ("sim", "mujoco")


def _modules(pkg) -> list[str]:
    return [m.name for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")]


def _loaded_after_import(module: str) -> set[str]:
    code = f"import sys, importlib; importlib.import_module({module!r}); print('\\n'.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return {m.split(".")[0] for m in out.stdout.split()}


@pytest.mark.parametrize("module", [m for m in _modules(nsa) if m != "nsa.cli"])
def test_core_imports_no_hardware(module: str) -> None:
    loaded = _loaded_after_import(module)
    bad = sorted(loaded & set(FORBIDDEN_IN_CORE))
    assert not bad, f"{module} imports {bad} at module level"


@pytest.mark.parametrize("module", _modules(robot))
def test_robot_never_imports_sim(module: str) -> None:
    loaded = _loaded_after_import(module)
    bad = sorted(loaded & set(FORBIDDEN_IN_ROBOT))
    assert not bad, f"{module} imports {bad}"
