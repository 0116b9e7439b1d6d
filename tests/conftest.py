"""Shared test fixtures: seeded generators (seed printed) and the real-data folder (skips if absent);
the ``serial`` marker on the tests that run against the wall clock (tests/realtime.py)."""

from __future__ import annotations

import atexit
import os
import re
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from nsa.parallel import bound_thread_pools
from nsa.paths import shared_data_dir

# The serial marker on the real-time tests and the guard on the rest (tests/realtime.py); reports and
# warnings an xdist worker sends are UTF-8 whatever a test logged (tests/utf8_reports.py); a property
# test draws what it drew in CI whatever the process imported first (tests/hypothesis_policy.py).
pytest_plugins = ["tests.realtime", "tests.utf8_reports", "tests.hypothesis_policy"]

os.environ.setdefault("MUJOCO_GL", "egl")
# One BLAS thread in the test process, as every nsa command runs (nsa.parallel): OpenBLAS's default
# pool only costs on these small products, and more so with a test on the other core. Tests that
# check the pool itself run a fresh interpreter without these variables (test_thread_pools.py).
bound_thread_pools()
# The user config folder (active speaker profile, calibration of the shipped rig) of the person
# running the tests must not change what `nsa live`/`nsa replay` do in them.
if "NSA_CONFIG" not in os.environ:
    os.environ["NSA_CONFIG"] = tempfile.mkdtemp(prefix="nsa-test-config-")
    atexit.register(shutil.rmtree, os.environ["NSA_CONFIG"], ignore_errors=True)  # one per run, not left in /tmp

# First-use costs. On a fresh machine the default corpus, bank, voice worlds and classifiers are
# built inside whichever test first needs them (in process or in a CLI subprocess), so that test's
# duration is mostly the build. Each test that added an entry to the user cache is listed at the
# end of the run ("[build]") with what it added; a warm cache lists nothing.
_CACHE_ROOT = Path(os.environ.get("NSA_CACHE") or Path.home() / ".cache" / "nsa")
_BUILDS: list[tuple[float, str, list[str]]] = []


def _cache_entries() -> set[str]:
    try:
        return {n for n in os.listdir(_CACHE_ROOT) if not n.startswith(".")}  # not builds under way
    except OSError:
        return set()


_STARTED: dict[str, tuple[set[str], float]] = {}


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    _STARTED[item.nodeid] = (_cache_entries(), time.perf_counter())
    yield
    _STARTED.pop(item.nodeid, None)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    # On the teardown report, which an xdist worker sends to the controller (user_properties
    # travel with it): the controller prints the summary.
    outcome = yield
    if call.when == "teardown" and item.nodeid in _STARTED:
        before, t0 = _STARTED[item.nodeid]
        made = sorted(_cache_entries() - before)
        if made:
            outcome.get_result().user_properties.append(("nsa_build", (time.perf_counter() - t0, made)))


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    for key, value in report.user_properties:
        if key == "nsa_build":
            seconds, made = value
            _BUILDS.append((seconds, report.nodeid, list(made)))


def pytest_terminal_summary(terminalreporter) -> None:
    if not _BUILDS:
        return
    tr = terminalreporter
    tr.write_sep("=", f"[build] {len(_BUILDS)} tests filled {_CACHE_ROOT} (setup + call + teardown, s)")
    if hasattr(tr.config, "workerinput") or getattr(tr.config.option, "numprocesses", None):
        tr.write_line("[build] on xdist workers an entry another worker made during a test is listed for it too")
    for seconds, nodeid, made in sorted(_BUILDS, reverse=True):
        kinds: dict[str, int] = {}
        for name in made:  # bank-classifier-<hash>.npz -> bank-classifier
            kind = re.sub(r"[-_][0-9a-f]{12,16}(\.npz)?$", "", name)
            kinds[kind] = kinds.get(kind, 0) + 1
        tr.write_line(f"[build] {seconds:7.1f} {nodeid}: "
                      + ", ".join(k if n == 1 else f"{k} x{n}" for k, n in kinds.items()))
    tr.write_line(f"[build] {sum(b[0] for b in _BUILDS):.1f} s in these tests in all")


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
