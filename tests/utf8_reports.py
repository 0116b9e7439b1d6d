"""Text that leaves an xdist worker is UTF-8, whatever a test logged, asserted or warned.

A file name that is not UTF-8 (Latin-1 bytes from an old share: tests/nsa/io/test_audio_names.py)
reaches Python as a str with surrogate escapes ('l\\udce4tin1 take.wav'). When a test logs such a
path, its report's "Captured log" section holds the surrogate; execnet sends str as strict UTF-8,
so the worker died with an INTERNALERROR (DumpError "strings must be utf-8 encodable") and its
remaining tests never ran (session 30). The same goes for an assertion message (the longrepr) and
a warning's text. Here such characters are written as escapes (the undecodable byte as ``\\xe4``,
any other lone surrogate as ``\\udcxx``) when the text is serialised; the test's outcome and every
encodable character are unchanged. Registered by tests/conftest.py; tests/test_utf8_reports.py runs
a worker on exactly these cases.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Generator
from typing import Any

import pytest


def _encodable(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def utf8_safe(value: Any) -> Any:
    """The same value with every str in it UTF-8 encodable (dicts, lists and tuples walked)."""
    if isinstance(value, str):
        if _encodable(value):
            return value
        try:  # the bytes the OS gave (os.fsdecode's surrogateescape), shown as \xe4
            raw = value.encode("utf-8", "surrogateescape")
        except UnicodeEncodeError:  # a surrogate not from surrogateescape
            return value.encode("utf-8", "backslashreplace").decode("utf-8")
        return raw.decode("utf-8", "backslashreplace")
    if isinstance(value, dict):
        return {utf8_safe(k): utf8_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [utf8_safe(v) for v in value]
    if isinstance(value, tuple):
        return tuple(utf8_safe(v) for v in value)
    return value


@pytest.hookimpl(wrapper=True)
def pytest_report_to_serializable(config: pytest.Config, report: Any) -> Generator[None, Any, Any]:
    # What xdist's worker sends for every test and failed collection report (sections, longrepr).
    data = yield
    return utf8_safe(data)


@pytest.hookimpl(tryfirst=True)
def pytest_warning_recorded(warning_message: warnings.WarningMessage, when: str, nodeid: str,
                            location: tuple[str, int, str] | None) -> None:
    # Before xdist's worker hook sends str(message): a copy of the warning with escaped arguments
    # (same class), or its escaped text when the class builds its text some other way.
    message = warning_message.message
    text = str(message)
    if _encodable(text):
        return
    if isinstance(message, Warning):
        safe = copy.copy(message)
        safe.args = utf8_safe(message.args)
        if _encodable(str(safe)):
            warning_message.message = safe
            return
    warning_message.message = utf8_safe(text)
