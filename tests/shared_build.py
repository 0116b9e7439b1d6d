"""A read-only test fixture built once per pytest run, however many xdist workers need it.

A session fixture is built once per worker (pytest-xdist runs one session in each), and a module
fixture once per module: the same files built two or five times over. ``build_once`` builds into
a folder of the run's own temporary tree that every worker of the run shares (pytest-xdist's
documented place for it: the parent of a worker's base temporary folder), under a file lock
(``nsa.paths.build_lock``): the first worker builds, the other waits and reads the same folder.
Only for what the tests read and never change (a test that changes what it is given copies it
first), and for builds whose result does not depend on the worker (seeded)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from nsa.paths import build_lock


def build_once(factory: pytest.TempPathFactory, name: str, build: Callable[[Path], None]) -> Path:
    """The folder ``shared-NAME`` of this run, ``build(folder)`` run in it by whichever worker asked
    first; a build cut short (its worker died) is started again from an empty folder."""
    base = factory.getbasetemp()
    root = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / f"shared-{name}"
    built = root / ".built"
    with build_lock(root):
        if not built.exists():
            shutil.rmtree(root, ignore_errors=True)
            root.mkdir(parents=True)
            build(root)
            built.touch()  # last: only a finished build is read
    return root
