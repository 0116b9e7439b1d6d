"""tests/shared_build.py: a fixture built with ``build_once`` is built once per run, on two xdist
workers as in one process, and every test reads the one build (what ``tracks_bank`` relies on)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.shared_build import build_once

ROOT = Path(__file__).resolve().parents[1]

# Two modules (loadfile puts them on different workers when there are two), each asking for the
# session fixture; the build notes itself in a file outside the run and takes a second, so the
# second worker asks while the first still builds.
CONFTEST = '''
import os, time
from pathlib import Path
import pytest
from tests.shared_build import build_once

@pytest.fixture(scope="session")
def thing(tmp_path_factory):
    def build(root):
        with open(os.environ["BUILDS"], "a") as f:
            f.write(os.environ.get("PYTEST_XDIST_WORKER", "main") + "\\n")
        time.sleep(1.0)
        (root / "made").write_text("once")
    return build_once(tmp_path_factory, "thing", build)
'''
MODULE = '''
import os, time
def test_reads_it(thing):
    time.sleep(0.5)
    assert (thing / "made").read_text() == "once"
    with open(os.environ["READS"], "a") as f:
        f.write(f"{os.environ.get('PYTEST_XDIST_WORKER', 'main')} {thing}\\n")
'''


def _run(folder: Path, *args: str) -> tuple[subprocess.CompletedProcess[str], list[str], list[list[str]]]:
    """The run, the workers that built, and (worker, folder) of each test that read it."""
    (folder / "conftest.py").write_text(CONFTEST)
    for name in ("test_one.py", "test_two.py"):
        (folder / name).write_text(MODULE)
    builds, reads = folder / "builds.txt", folder / "reads.txt"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "BUILDS": str(builds), "READS": str(reads)}
    env.pop("PYTEST_XDIST_WORKER", None)
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                          "--basetemp", str(folder / "tmp"), *args, "test_one.py", "test_two.py"],
                         cwd=folder, env=env, capture_output=True, text=True, timeout=300)
    return (out, builds.read_text().split() if builds.exists() else [],
            [ln.split() for ln in reads.read_text().splitlines()] if reads.exists() else [])


def test_two_workers_build_it_once_and_read_the_same_folder(tmp_path: Path) -> None:
    out, builds, reads = _run(tmp_path, "-n", "2", "--dist", "loadfile")
    assert out.returncode == 0 and "2 passed" in out.stdout, (out.stdout + out.stderr)[-3000:]
    assert sorted(w for w, _ in reads) == ["gw0", "gw1"], reads  # a module on each worker: both needed it
    assert len(builds) == 1 and builds[0] in ("gw0", "gw1"), builds
    assert len({folder for _, folder in reads}) == 1, reads


def test_one_process_builds_it_once(tmp_path: Path) -> None:
    out, builds, reads = _run(tmp_path)
    assert out.returncode == 0 and "2 passed" in out.stdout, (out.stdout + out.stderr)[-3000:]
    assert builds == ["main"] and len(reads) == 2 and len({folder for _, folder in reads}) == 1, (builds, reads)


def test_a_build_cut_short_is_built_again(tmp_path_factory: pytest.TempPathFactory) -> None:
    name = f"cut-short-{os.getpid()}"  # this test's own, in the run's shared folder
    calls: list[list[str]] = []

    def dies(root: Path) -> None:
        (root / "half").write_text("x")
        raise RuntimeError("worker killed mid-build")

    def builds(root: Path) -> None:
        calls.append(sorted(p.name for p in root.iterdir()))
        (root / "made").write_text("once")

    with pytest.raises(RuntimeError):
        build_once(tmp_path_factory, name, dies)
    root = build_once(tmp_path_factory, name, builds)
    assert calls == [[]], "built again from an empty folder, not over the half build"
    assert build_once(tmp_path_factory, name, builds) == root and len(calls) == 1
    assert (root / "made").read_text() == "once"
