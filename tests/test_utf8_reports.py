"""An xdist worker survives a test whose log line, assertion or warning holds a non-UTF-8 file name
(tests/utf8_reports.py): session 30's two-pass runs lost a worker, and every test it had left, on
test_audio_names' Latin-1 name in a captured log line."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from tests.utf8_reports import utf8_safe

ROOT = Path(__file__).resolve().parents[1]

# Each way a test's text reaches the report: a captured log line (session 30's crash), an assertion
# message (longrepr), a warning, and print (captured stdout).
TINY = '''
import logging, os, warnings
NAME = os.fsdecode(b"l\\xe4tin1 take.wav")
def test_logs_the_name():
    logging.getLogger("nsa.io.audio").warning("%s: 0.125%% of samples are clipped", NAME)
def test_prints_the_name():
    print(NAME)
def test_warns_with_the_name():
    warnings.warn(f"{NAME}: odd")
def test_fails_naming_the_name():
    assert NAME == "take.wav"
def test_plain():
    assert 1 + 1 == 2
'''


def _run_on_two_workers(folder: Path, *plugin: str) -> subprocess.CompletedProcess[str]:
    (folder / "test_tiny.py").write_text(TINY, encoding="utf-8")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider", *plugin,
                           "-n", "2", "test_tiny.py"], cwd=folder, env=env, capture_output=True, text=True,
                          errors="backslashreplace", timeout=300)


def test_a_worker_reports_a_non_utf8_name_in_a_log_line_an_assertion_and_a_warning(tmp_path: Path) -> None:
    out = _run_on_two_workers(tmp_path, "-p", "tests.utf8_reports")
    text = out.stdout + out.stderr
    assert "INTERNALERROR" not in text, text[-3000:]
    assert out.returncode == 1, text[-3000:]  # the one failing test, reported as a failure
    assert "1 failed, 4 passed, 1 warning" in text, text[-3000:]
    assert "l\\xe4tin1 take.wav: 0.125% of samples are clipped" in text  # the log line, the byte escaped
    assert "l\\xe4tin1 take.wav: odd" in text  # the warning


def test_without_it_the_worker_crashes_on_the_same_tests(tmp_path: Path) -> None:
    """The hazard is real with the pinned pytest-xdist: without the plugin the same run is an INTERNALERROR."""
    out = _run_on_two_workers(tmp_path)
    assert "INTERNALERROR" in out.stdout + out.stderr, (out.stdout + out.stderr)[-3000:]


def test_only_unencodable_text_changes() -> None:
    latin1 = os.fsdecode(b"l\xe4tin1")
    assert utf8_safe("l\u00e4cheln \u00fc") == "l\u00e4cheln \u00fc"  # UTF-8 umlauts kept as they are
    assert utf8_safe(latin1) == "l\\xe4tin1"
    assert utf8_safe("\ud800x") == "\\ud800x"  # a lone surrogate not from a file name
    data = {"sections": [("Captured log call", f"W {latin1}")], "n": 3, "k": (latin1, None)}
    assert utf8_safe(data) == {"sections": [("Captured log call", "W l\\xe4tin1")], "n": 3, "k": ("l\\xe4tin1", None)}
    for value in (latin1, "\ud800", "\udcff\udc80"):
        utf8_safe(value).encode("utf-8")
