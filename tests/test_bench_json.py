"""`nsa bench --json` files say which nsa wrote them (session 30, C): the combined file and each
benchmark's own object carry ``nsa_version`` (keys added; docs/JSON.md)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

from nsa import __version__

BENCH = Path(__file__).resolve().parents[1] / "bench"


def _module(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"nsa_test_{name}", BENCH / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_a_benchmarks_object_and_file_carry_the_version(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(BENCH))
    report = _module("_report").report
    obj = report("tiny", [{"a": 1.0}], {"extra": 2}, out_dir=tmp_path)
    assert obj["nsa_version"] == __version__
    assert json.loads((tmp_path / "tiny.json").read_text())["nsa_version"] == __version__


def test_the_combined_file_carries_the_version(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """run_all's ``--json`` file (what `nsa bench --json FILE` writes), over one tiny benchmark."""
    tiny = tmp_path / "bench_tiny.py"
    tiny.write_text("def main(argv):\n    return {'rows': [], 'argv': list(argv)}\n")
    run_all = _module("run_all")
    monkeypatch.setattr(run_all, "discover", lambda only=None: [tiny])
    monkeypatch.setattr(sys, "path", list(sys.path))  # run() puts bench/ first on it
    out = tmp_path / "all.json"
    assert run_all.main(["--quick", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["nsa_version"] == __version__
    assert doc["results"] == {"bench_tiny": {"rows": [], "argv": ["--quick"]}} and doc["failed"] == {}
