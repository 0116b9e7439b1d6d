"""Which tests run against the wall clock, and so run in the suite's serial pass.

`make test-parallel` runs the suite in two passes: every test not marked ``serial`` on two xdist workers
(``pytest -n 2 -m "not serial"``), then the ``serial`` ones alone (``pytest -m serial``). A test is
serial when its outcome depends on getting a CPU when the wall clock says so: a servo chain behind
a real pty (the tty layer hands packets over in real time), the frame loop at SCHED_FIFO, a paced
live run (``--realtime``, ``realtime=True``, ``paced=True``), a PulseAudio device, or a wall-clock
bound. Beside a second test on the other core such a test could fail, or pass only because the
machine happened to be idle. docs/TESTING.md says why each module below is here.

Three ways in: the module is listed in ``SERIAL_MODULES`` (its fixtures or helpers do the
real-time part), the test function's own source names one of ``REAL_TIME_WORDS``, or the test is
marked ``@pytest.mark.serial``. tests/test_serial.py checks the list against the tree.
"""

from __future__ import annotations

import re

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
    "tests/nsa/live/test_hardware_seam.py": "a paced run through the real SDK on a pty chain",
    "tests/nsa/live/test_replay.py": "nsa replay through the real SDK on a pty; a killed replay's torque",
    "tests/nsa/live/test_mic_device.py": "a PulseAudio virtual microphone read in real time",
    "tests/nsa/live/test_event_lines.py": "event lines while a paced session runs; a 50 ms wall-clock bound",
    "tests/nsa/live/test_mock_paced.py": "a paced live run on the mock backend",
    "tests/nsa/live/test_source_start.py": "real-time sources: when the first block arrives",
}

# Words in a test function's own source that say it runs against the wall clock.
REAL_TIME_WORDS = re.compile(r"PtyChain|\bpty_chain\b|\bchain_process\b|SCHED_FIFO|realtime_priority=True"
                             r"|virtual_mic|--realtime|realtime=True|paced=True")


def is_serial(module: str, source: str) -> bool:
    """Whether a test (its module's path from the repository root, POSIX; its function's source)
    belongs to the serial pass."""
    return module in SERIAL_MODULES or REAL_TIME_WORDS.search(source) is not None
