"""The serial pass gets the real-time tests (tests/realtime.py, docs/TESTING.md): `make test` runs
``-m "not serial"`` on two workers and ``-m serial`` alone, so a real-time test that lost its mark
would run beside another test, and a listed module that was renamed would lose its tests' mark."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tests.realtime import SERIAL_MODULES, is_serial

ROOT = Path(__file__).resolve().parents[1]


def test_every_listed_module_exists_and_holds_tests() -> None:
    for module, why in SERIAL_MODULES.items():
        path = ROOT / module
        assert path.is_file(), f"{module} ({why}) is listed as serial but does not exist: rename it in tests/realtime.py"
        assert "def test_" in path.read_text(encoding="utf-8"), f"{module} holds no test"


def test_a_test_that_names_a_real_time_part_is_serial_and_a_plain_one_is_not() -> None:
    plain = "def test_x(tmp_path):\n    assert 1 + 1 == 2\n"
    assert not is_serial("tests/nsa/test_x.py", plain)
    for words in ("with PtyChain(chain) as pty:", "def test_x(pty_chain):", "def test_x(chain_process):",
                  "os.SCHED_FIFO", 'main(["live", "--input-file", "a.wav", "--realtime"])',
                  "ArraySource(sig, SR, realtime=True)", "pipe.run(src, paced=True)",
                  "realtime_priority=True", "from tools.virtual_mic import VirtualMic as virtual_mic"):
        assert is_serial("tests/nsa/test_x.py", f"def test_x():\n    {words}\n"), words
    assert is_serial("tests/robot/test_output_process.py", plain)


def _collected(marker: str, *files: str) -> set[str]:
    out = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
                          "-m", marker, *files], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    return {line.split("[")[0] for line in out.stdout.splitlines() if "::" in line}


def test_the_mark_is_there_before_m_selects_on_it() -> None:
    """Through pytest itself: a listed module's tests and a SCHED_FIFO test in a module of plain
    ones go to the serial pass, the plain ones to the parallel pass, none to both or neither."""
    files = ("tests/robot/test_port_deadline.py", "tests/nsa/live/test_output.py")
    serial, rest = _collected("serial", *files), _collected("not serial", *files)
    fifo = ("tests/nsa/live/test_output.py::test_the_frame_loop_priority_is_raised_and_restored"
            "_and_a_worker_does_not_keep_real_time")
    assert fifo in serial and fifo not in rest
    assert {n for n in serial if n.startswith(files[0])} and not {n for n in rest if n.startswith(files[0])}
    assert {n for n in rest if n.startswith(files[1])}, "the plain frame-loop tests run in the parallel pass"
    assert not serial & rest


# A tree of its own for the plugin (tests/realtime.py): a module whose real-time part is only in a
# fixture, none of it listed or marked (C's low in session 30's review), and one whose fixture opens
# a pty through code outside tests/ and tools/ (as nsa/ or robot/ code would), where no scan looks.
FIXTURE_PTY = '''
import os
import pytest

@pytest.fixture(scope="module")
def pty_pair():
    master, slave = os.openpty()
    yield master, slave
    os.close(master)
    os.close(slave)

def test_reads_from_the_pair(pty_pair):
    assert pty_pair[0] != pty_pair[1]

def test_plain():
    assert 1 + 1 == 2
'''
HIDDEN_PTY = '''
import pytest
import opener

@pytest.fixture
def pair():
    return opener.open_pair()

def test_reads_from_a_pair_opened_elsewhere(pair):
    assert pair[0] != pair[1]

def test_starts_a_sound_server():
    opener.start_sound_server()

def test_plain_too():
    assert 2 * 2 == 4
'''
OPENER = '''
import os, subprocess, sys
from pathlib import Path

def open_pair():
    return os.openpty()

def start_sound_server():
    subprocess.run([str(Path(__file__).parent / "bin" / "pulseaudio")], check=True)
'''


def _plugin_run(tree: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tree), str(ROOT)])}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider", "-p", "tests.realtime",
                           "--import-mode=importlib", "--rootdir", str(tree), *args, "tests"],
                          cwd=tree, env=env, capture_output=True, text=True, timeout=300)


def _tree(tmp_path: Path) -> Path:
    (tmp_path / "tests").mkdir()
    (tmp_path / "bin").mkdir()
    (tmp_path / "tests" / "test_fixture_pty.py").write_text(FIXTURE_PTY, encoding="utf-8")
    (tmp_path / "tests" / "test_hidden_pty.py").write_text(HIDDEN_PTY, encoding="utf-8")
    (tmp_path / "opener.py").write_text(OPENER, encoding="utf-8")
    server = tmp_path / "bin" / "pulseaudio"  # a stand-in: the guard looks at the program's name
    server.write_text("#!/bin/sh\nexit 0\n", encoding="utf-8")
    server.chmod(0o755)
    return tmp_path


def test_a_pty_in_a_fixture_of_an_unlisted_module_goes_to_the_serial_pass(tmp_path: Path) -> None:
    tree = _tree(tmp_path)
    serial = _plugin_run(tree, "--collect-only", "-m", "serial")
    rest = _plugin_run(tree, "--collect-only", "-m", "not serial")
    assert serial.returncode == 0 and rest.returncode == 0, serial.stdout[-2000:] + rest.stdout[-2000:]
    assert "tests/test_fixture_pty.py::test_reads_from_the_pair" in serial.stdout, serial.stdout[-2000:]
    assert "test_reads_from_the_pair" not in rest.stdout
    assert "tests/test_fixture_pty.py::test_plain" in rest.stdout and "test_plain" not in serial.stdout


def test_a_test_not_serial_that_opens_a_pty_or_starts_pulseaudio_fails_naming_it(tmp_path: Path) -> None:
    """The guard at run time, where the scan cannot see (a pty opened by code outside tests/)."""
    out = _plugin_run(_tree(tmp_path), "-m", "not serial")
    text = out.stdout + out.stderr
    assert out.returncode == 1, text[-3000:]
    assert "4 passed, 1 deselected, 2 errors" in text, text[-3000:]  # the two calls pass; their teardowns fail
    assert ("tests/test_hidden_pty.py::test_reads_from_a_pair_opened_elsewhere opened a pty (os.openpty) but is not"
            " marked serial") in text, text[-3000:]
    assert "test_starts_a_sound_server opened a PulseAudio server (subprocess pulseaudio)" in text, text[-3000:]
    assert "List tests/test_hidden_pty.py in tests/realtime.py SERIAL_MODULES" in text
