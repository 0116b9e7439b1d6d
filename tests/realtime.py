"""Which tests run against the wall clock, and so run in the suite's serial pass.

`make test` runs the suite in two passes: every test not marked ``serial`` on two xdist workers
(``pytest -n 2 -m "not serial"``), then the ``serial`` ones alone (``pytest -m serial``). A test is
serial when its outcome depends on getting a CPU when the wall clock says so: a servo chain behind
a real pty (the tty layer hands packets over in real time), the frame loop at SCHED_FIFO, a paced
live run (``--realtime``, ``realtime=True``, ``paced=True``), a PulseAudio device, or a wall-clock
bound. Beside a second test on the other core such a test could fail, or pass only because the
machine happened to be idle. docs/TESTING.md says why each module below is here.

Three ways in: the module is listed in ``SERIAL_MODULES``, the source of the test, of a fixture it
uses (directly or through another fixture) or of a helper in tests/ or tools/ that any of these
calls names one of ``REAL_TIME_WORDS``, or the test is marked ``@pytest.mark.serial``. And a guard
at run time (session 31, C's review of session 30: a pty in a fixture of an unlisted module ran in
the parallel pass unseen): a test not marked serial that opens a pty (os.openpty) or starts
PulseAudio in the test process fails at its teardown, naming what it opened. SCHED_FIFO is not
guarded: every live output raises its frame loop to SCHED_FIFO where allowed, paced or not, and an
unpaced run does not wait on the wall clock; the paced ones are caught by their words. Neither sees
a pty opened in a child process (a spawned server, an ``nsa servo simulate`` subprocess): the word
``ChainProcess`` covers the one helper that does that today; a new one under another name needs
its word here or its module listed.
This module is a pytest plugin (tests/conftest.py registers it); tests/test_serial.py checks the
list against the tree and runs both on new modules.
"""

from __future__ import annotations

import functools
import inspect
import linecache
import os
import re
import sys
import types
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

# Modules whose every test is real time, mostly through a fixture or helper the scan of a test's
# own source cannot see (a pty chain built in a fixture, a child process serving a pty).
SERIAL_MODULES: dict[str, str] = {
    "tests/robot/test_cli.py": "nsa servo/replay/live against a simulated chain behind a pty",
    "tests/robot/test_kill.py": "SIGKILL of nsa replay on a pty chain: torque off within a bound",
    "tests/robot/test_output_process.py": "the output process at SCHED_FIFO, mlockall, rate and timing bounds",
    "tests/robot/test_output_process_hangup.py": "the output process's watchdog on a pty chain",
    "tests/robot/test_output_process_mutants.py": "the output process on a pty chain (mutants)",
    "tests/robot/test_port_deadline.py": "read deadlines on a real openpty pair",
    "tests/robot/test_torque_paths.py": "torque paths of a chain served by a child process over a pty",
    "tests/nsa/live/test_drive_fault_stop.py": "a live drive stopped by a fault at SCHED_FIFO",
    "tests/nsa/live/test_output_process_live.py": "nsa live's output process on a pty chain",
    "tests/nsa/live/test_start_watchdog.py": "the start watchdog of a paced run on a pty chain",
    "tests/nsa/live/test_integrator_pipes.py": "nsa live on a pty chain served by a child process",
    "tests/nsa/live/test_mic_device.py": "a PulseAudio virtual microphone read in real time",
    "tests/nsa/live/test_event_lines.py": "event lines while a paced session runs; a 50 ms wall-clock bound",
    "tests/nsa/live/test_mock_paced.py": "a paced live run on the mock backend",
    "tests/nsa/live/test_source_start.py": "real-time sources: when the first block arrives",
}

# Words in a test function's own source that say it runs against the wall clock.
REAL_TIME_WORDS = re.compile(r"PtyChain|\bpty_chain\b|\bchain_process\b|ChainProcess|\bopenpty\b|SCHED_FIFO"
                             r"|realtime_priority=True|virtual_mic|VirtualMic|--realtime|realtime=True|paced=True")


def is_serial(module: str, source: str) -> bool:
    """Whether a test (its module's path from the repository root, POSIX; its function's source)
    belongs to the serial pass."""
    return module in SERIAL_MODULES or REAL_TIME_WORDS.search(source) is not None


# The repository root (pytest's rootdir once configured: tests/test_serial.py runs this plugin on a
# tree of its own). Where a test's real-time part can hide: the suite's own helpers and fixtures
# (tests/) and tools/ (the virtual microphone). nsa/ and robot/ are what is under test: a test
# reaches their real-time parts by a name the words above hold (PtyChain, --realtime, ...), and a
# walk through them would reach PtyChain from nsa.cli.main, i.e. from every CLI test.
_ROOT = Path(__file__).resolve().parents[1]


@functools.cache
def _file_scanned(filename: str) -> bool:
    path = Path(filename).resolve()
    return any(path.is_relative_to(_ROOT / folder) for folder in ("tests", "tools"))


def _defined_here(obj: Any) -> bool:
    try:
        return _file_scanned(inspect.getfile(obj))
    except (TypeError, OSError):
        return False


def _last_line(code: types.CodeType) -> int:
    nested = [_last_line(c) for c in code.co_consts if isinstance(c, types.CodeType)]
    return max([line for _, _, line in code.co_lines() if line is not None] + nested + [code.co_firstlineno])


@functools.cache
def _source(obj: Any) -> str:
    """A function's lines (decorators to its last line: its code objects say where), or a class's
    methods'. From linecache, not inspect.getsource, which tokenizes per call and parses a class's
    whole module."""
    if inspect.isclass(obj):
        return "\n".join(_source(m) for m in vars(obj).values() if inspect.isfunction(m))
    code = getattr(inspect.unwrap(obj), "__code__", None)
    lines = linecache.getlines(code.co_filename) if code is not None else []
    return "".join(lines[code.co_firstlineno - 1:_last_line(code)]) if code is not None and lines else ""


def _names(code: types.CodeType) -> Iterator[str]:
    yield from code.co_names
    for const in code.co_consts:
        if isinstance(const, types.CodeType):  # a nested function, lambda or comprehension
            yield from _names(const)


@functools.cache
def _helpers(obj: Any) -> tuple[Any, ...]:
    """The functions and classes of tests/ or tools/ that obj's code names (module globals)."""
    functions = [m for m in vars(obj).values() if inspect.isfunction(m)] if inspect.isclass(obj) else [obj]
    found: list[Any] = []
    for function in functions:
        function = inspect.unwrap(function)
        code, scope = getattr(function, "__code__", None), getattr(function, "__globals__", {})
        if code is None:
            continue
        for name in _names(code):
            target = scope.get(name)
            if (inspect.isfunction(target) or inspect.isclass(target)) and _defined_here(target):
                found.append(target)
    return tuple(found)


@functools.cache
def _own_word(obj: Any) -> str | None:
    found = REAL_TIME_WORDS.search(_source(obj))
    return None if found is None else found.group(0)


def real_time_part(roots: list[Callable[..., Any]]) -> str | None:
    """The first function or class (a test, its fixtures, and transitively the helpers in tests/ and
    tools/ their code names) whose source names a real-time part, as 'module.name: word', or None."""
    seen: set[Any] = set()
    todo = [inspect.unwrap(r) for r in roots]
    while todo:
        obj = todo.pop(0)
        if obj in seen:
            continue
        seen.add(obj)
        word = _own_word(obj)
        if word is not None:
            return f"{getattr(obj, '__module__', '?')}.{getattr(obj, '__qualname__', obj)}: {word}"
        todo.extend(_helpers(obj))
    return None


def item_roots(item: Any) -> list[Callable[..., Any]]:
    """A collected test's function and the fixtures it uses, directly or through other fixtures,
    that tests/ or tools/ define (pytest's own, such as tmp_path, hold no real-time part)."""
    roots: list[Callable[..., Any]] = []
    function = getattr(item, "function", None)
    if function is not None:
        roots.append(function)
    info = getattr(item, "_fixtureinfo", None)
    for name in getattr(info, "names_closure", ()):
        for fixturedef in getattr(info, "name2fixturedefs", {}).get(name, ()):
            if _defined_here(fixturedef.func):
                roots.append(fixturedef.func)
    return roots


def module_of(item: Any) -> str:
    """The test's module as SERIAL_MODULES names it: its path from the repository root (POSIX)."""
    path = Path(item.path).resolve()
    return path.relative_to(_ROOT).as_posix() if path.is_relative_to(_ROOT) else path.as_posix()


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark the real-time tests ``serial``, before ``-m`` selects on it."""
    for item in items:
        if module_of(item) in SERIAL_MODULES or real_time_part(item_roots(item)) is not None:
            item.add_marker(pytest.mark.serial)


# -- the guard at run time ------------------------------------------------------------------------
_OPENED: list[str] = []   # what the test process opened, in order: 'a pty (os.openpty)', ...
_real_openpty = os.openpty


def _openpty_seen() -> tuple[int, int]:
    _OPENED.append("a pty (os.openpty)")
    return _real_openpty()


def _audit(event: str, args: tuple[Any, ...]) -> None:
    if event == "subprocess.Popen":
        argv = args[1] if isinstance(args[1], (list, tuple)) and args[1] else [args[0]]
        if Path(os.fsdecode(argv[0])).name == "pulseaudio":
            _OPENED.append("a PulseAudio server (subprocess pulseaudio)")


def pytest_configure(config: pytest.Config) -> None:
    # A spy, not a fake (STYLE's counter-example is a module global replaced to fake hardware): it
    # calls the real os.openpty and only notes the call; put back at unconfigure.
    global _ROOT
    _ROOT = config.rootpath.resolve()
    _file_scanned.cache_clear()
    if not any(line.startswith("serial:") for line in config.getini("markers")):  # pyproject.toml has it
        config.addinivalue_line("markers", "serial: runs against the wall clock (tests/realtime.py)")
    os.openpty = _openpty_seen  # pty.openpty and robot/simulated/pty.py call it through os
    sys.addaudithook(_audit)    # for good (audit hooks cannot be removed): it only appends a line


def pytest_unconfigure(config: pytest.Config) -> None:
    os.openpty = _real_openpty


_BEFORE: dict[str, int] = {}


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Any:
    _BEFORE[item.nodeid] = len(_OPENED)
    yield
    _BEFORE.pop(item.nodeid, None)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Any:
    outcome = yield
    report = outcome.get_result()
    if call.when != "teardown" or item.get_closest_marker("serial") is not None:
        return
    opened = _OPENED[_BEFORE.get(item.nodeid, len(_OPENED)):]
    if opened and report.outcome != "failed":
        report.outcome = "failed"
        report.longrepr = (f"{item.nodeid} opened {', '.join(sorted(set(opened)))} but is not marked serial: it runs"
                           f" beside other tests in the parallel pass. List {module_of(item)} in"
                           " tests/realtime.py SERIAL_MODULES (with why), or mark the test @pytest.mark.serial")
