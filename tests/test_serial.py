"""The serial pass gets the real-time tests (tests/realtime.py, docs/TESTING.md): `make test-parallel` runs
``-m "not serial"`` on two workers and ``-m serial`` alone, so a real-time test that lost its mark
would run beside another test, and a listed module that was renamed would lose its tests' mark."""

from __future__ import annotations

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
