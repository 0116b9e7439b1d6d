"""The robot loaders under hypothesis, through the one fuzz harness (bench/bench_fuzz.py, which
runs 2000 cases each): the Protocol 2.0 status packet as the host reads it, rig.toml and the
calibration JSON raise only their documented errors, never hang, never crash."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

from robot.errors import CommError
from robot.simulated import fuzz as robot_fuzz

BENCH = Path(__file__).resolve().parents[2] / "bench" / "bench_fuzz.py"


def _harness() -> ModuleType:
    if "bench_fuzz" not in sys.modules:
        spec = importlib.util.spec_from_file_location("bench_fuzz", BENCH)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules["bench_fuzz"] = module  # the worker processes find their targets by name
        spec.loader.exec_module(module)
    return sys.modules["bench_fuzz"]


def test_a_valid_status_packet_reads_and_a_garbled_one_is_a_documented_error() -> None:
    robot_fuzz.status_packet(robot_fuzz.valid_status())
    bad = bytearray(robot_fuzz.valid_status())
    bad[-1] ^= 0xFF
    with pytest.raises(CommError, match="garbled") as e:
        robot_fuzz.status_packet(bytes(bad))
    assert e.value.cause == "corrupt"


@pytest.mark.parametrize("loader", ["protocol2_status_packet", "rig_toml", "calibration_json"])
def test_fuzzed_robot_loader_raises_only_documented_errors_and_never_hangs(loader, seed) -> None:
    result = _harness().fuzz(loader, 60, seed=seed)
    row = result.row()
    print(f"[fuzz] {row}")
    assert row["cases"] == 60 and row["tracebacks"] == 0, result.examples
    assert row["hangs"] == 0 and row["crashes"] == 0, (row, result.kept)
