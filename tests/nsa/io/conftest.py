"""The fuzz harness of bench/bench_fuzz.py (one registry of loaders for the bench and the tests)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

BENCH = Path(__file__).resolve().parents[3] / "bench"


@pytest.fixture(scope="session")
def fuzz() -> ModuleType:
    if "bench_fuzz" not in sys.modules:
        spec = importlib.util.spec_from_file_location("bench_fuzz", BENCH / "bench_fuzz.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules["bench_fuzz"] = module  # the worker processes find their targets by name
        spec.loader.exec_module(module)
    return sys.modules["bench_fuzz"]


@pytest.fixture(scope="session")
def assert_clean():
    return _assert_clean


def _assert_clean(result, *, reaches_parser: bool = True) -> None:
    """No traceback, hang or crash; and the cases exercised both sides of the loader."""
    row = result.row()
    print(f"[fuzz] {row}")
    assert row["tracebacks"] == 0, result.examples
    assert row["hangs"] == 0 and row["crashes"] == 0, (row, result.kept)
    assert row["cases"] >= 1 and row["documented_errors"] > 0, row
    if reaches_parser:
        assert row["loaded"] > 0, row  # some mutations keep the file readable: the parser was reached
