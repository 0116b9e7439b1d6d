"""Under CI a property test draws the same examples whatever the process imported before it
(tests/hypothesis_policy.py), and a failure prints what reproduces it: session 31's CI met an
input of test_events_young_floor that the same file run alone never drew."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STORAGE = ROOT / ".hypothesis"   # where the suite's own runs keep it (pytest runs from the root)

# What an xdist worker may have imported before a property test, besides the test's own imports.
OTHER_MODULES = "nsa.live.events,nsa.hmm.adapt,nsa.corpus.channel,robot.safety"

PROPERTY = '''
import importlib, json, os
for name in filter(None, os.environ.get("IMPORT_FIRST", "").split(",")):
    importlib.import_module(name)
from hypothesis import given, settings, strategies as st

DRAWN = []

@settings(max_examples=300)
@given(st.integers(), st.floats(allow_nan=False), st.text(max_size=8))
def test_draws(i, x, s):
    DRAWN.append([i, x, s])

def teardown_module():
    with open(os.environ["DRAWS_OUT"], "w") as f:
        json.dump(DRAWN, f)
'''

FAILING = '''
from hypothesis import given, strategies as st

@given(st.integers())
def test_small(i):
    assert i < 1000
'''


def _run(folder: Path, name: str, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    # one Hypothesis storage folder for all runs: its cache of each source file's literals is read
    # (0.8 s), not parsed anew (4 s) in every run
    full = {**os.environ, "PYTHONPATH": str(ROOT), "CI": "true", "HYPOTHESIS_STORAGE_DIRECTORY": str(STORAGE), **env}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args, name],
                          cwd=folder, env=full, capture_output=True, text=True, timeout=300)


def _draws(folder: Path, tag: str, imports: str, *plugin: str) -> list:
    (folder / "test_property.py").write_text(PROPERTY)
    out_file = folder / f"draws_{tag}.json"
    run = _run(folder, "test_property.py", *plugin, IMPORT_FIRST=imports, DRAWS_OUT=str(out_file))
    assert run.returncode == 0, (run.stdout + run.stderr)[-3000:]
    return json.loads(out_file.read_text())


def test_under_ci_the_draws_do_not_depend_on_what_was_imported_first(tmp_path: Path) -> None:
    alone = _draws(tmp_path, "alone", "", "-p", "tests.hypothesis_policy")
    after_others = _draws(tmp_path, "after", OTHER_MODULES, "-p", "tests.hypothesis_policy")
    assert len(alone) >= 300
    assert alone == after_others


def test_without_the_policy_the_same_draws_did_depend_on_it(tmp_path: Path) -> None:
    """The hazard is real with the pinned Hypothesis: its derandomized draws take constants from
    the modules imported so far."""
    alone = _draws(tmp_path, "alone", "")
    after_others = _draws(tmp_path, "after", OTHER_MODULES)
    assert alone != after_others


def test_a_failure_under_ci_prints_what_reproduces_it(tmp_path: Path) -> None:
    (tmp_path / "test_failing.py").write_text(FAILING)
    run = _run(tmp_path, "test_failing.py", "-p", "tests.hypothesis_policy")
    text = run.stdout + run.stderr
    assert run.returncode == 1, text[-3000:]
    assert "Failing test case: test_small(" in text and "i=1000," in text, text[-3000:]
    assert "@reproduce_failure(" in text, text[-3000:]   # print_blob: the example without the draws


def test_this_suite_runs_under_the_policy() -> None:
    """tests/conftest.py registers it: the pool is the project's, the profile is CI's under CI."""
    from hypothesis import settings
    from hypothesis._settings import is_in_ci
    from hypothesis.internal.conjecture import providers

    from tests.hypothesis_policy import project_constants

    pinned, expected = providers._get_local_constants(), project_constants()
    assert (list(pinned.integers), list(pinned.floats), list(pinned.strings)) == \
        (list(expected.integers), list(expected.floats), list(expected.strings))
    assert settings.default.derandomize == is_in_ci() and settings.default.print_blob
    assert (settings.default.database is None) == is_in_ci()
