"""Hypothesis for this suite: what a property test draws depends on the test and the tree only, not
on which modules the process imported before it, so a CI failure reproduces locally with the same
command (``CI=true pytest <node id>``, or ``--hypothesis-profile=nsa-ci``).

What Hypothesis 6.173.2 does by itself (hypothesis/_settings.py): when it sees CI (``CI`` set, or a
vendor's variable) it loads its built-in ``ci`` profile: ``derandomize=True`` (each test's
examples seeded from the test's own source), ``database=None``, ``print_blob=True``,
``deadline=None``, ``too_slow`` suppressed. Derandomized draws were still not a function of the
test: with probability 0.05 a draw takes a constant, half the time from the "local constants"
pool, the literals of every non-test module of this tree *that the process has imported so far*
(hypothesis/internal/conjecture/providers.py, ``_get_local_constants``). An xdist worker that had
imported other modules drew other examples than the same file run alone (session 31:
test_events_young_floor's failing input, met in CI, never alone).

The policy:

- the pool is pinned to the literals of every module of the project's packages (``PACKAGES``),
  read from their files once, whatever the process has imported: the thresholds and sizes of the
  code under test are still drawn (the point of the feature), in every process alike;
- under CI the ``nsa-ci`` profile (Hypothesis's ``ci`` settings, named here so that a local run
  can ask for it and so they do not hang on Hypothesis's detection of CI); elsewhere ``nsa-dev``:
  random draws and the example database (``.hypothesis/``), with ``print_blob`` too. Either way a
  failure prints the falsifying example and its ``@reproduce_failure`` line.

No test's ``max_examples`` is changed. The pin reaches into Hypothesis's internals, which the
pinned version (pyproject.toml) makes safe: ``pin_local_constants`` fails loudly if they moved, and
tests/test_hypothesis_policy.py runs the same property after different imports under ``CI=true``.
"""

from __future__ import annotations

import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, settings
from hypothesis._settings import is_in_ci

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("nsa", "robot", "sim")   # the packages setup.py installs: the code under test

CI_PROFILE = "nsa-ci"
DEV_PROFILE = "nsa-dev"

settings.register_profile(CI_PROFILE, derandomize=True, database=None, print_blob=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile(DEV_PROFILE, print_blob=True)


def project_constants(root: Path = ROOT, packages: tuple[str, ...] = PACKAGES) -> Any:
    """The literals Hypothesis would collect from every module of ``packages``, read from the files
    (nothing imported), in Hypothesis's own sorted sets so the pool's order is deterministic."""
    from hypothesis.internal.constants_ast import Constants, constants_from_module
    from hypothesis.internal.floats import float_to_int
    from sortedcontainers import SortedSet

    pool = Constants(integers=SortedSet(), floats=SortedSet(key=float_to_int), bytes=SortedSet(),
                     strings=SortedSet())
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            stand_in = types.ModuleType(f"_nsa_constants.{path.stem}")   # its file is all Hypothesis reads
            stand_in.__file__ = str(path)
            pool |= constants_from_module(stand_in)
    return pool


def pin_local_constants(pool: Callable[[], Any]) -> None:
    """Every draw of a "local constant" takes it from ``pool()`` (called once, at the first such
    draw: not while pytest starts, where Hypothesis warns of storage access), whatever the process
    has imported."""
    from hypothesis.internal.conjecture import providers

    if not callable(getattr(providers, "_get_local_constants", None)) or not hasattr(providers, "CONSTANTS_CACHE"):
        raise RuntimeError("hypothesis.internal.conjecture.providers has no _get_local_constants/CONSTANTS_CACHE: "
                           "the pinned Hypothesis changed; revisit tests/hypothesis_policy.py")
    made: list[Any] = []

    def pinned() -> Any:
        if not made:
            made.append(pool())
        return made[0]

    providers._get_local_constants = pinned
    providers.CONSTANTS_CACHE.cache.clear()   # built from the old pool, if anything drew already


settings.load_profile(CI_PROFILE if is_in_ci() else DEV_PROFILE)
pin_local_constants(project_constants)
