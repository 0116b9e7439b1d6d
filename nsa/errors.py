"""Errors of the nsa core. Each also subclasses the standard exception a caller would expect."""

from __future__ import annotations

from pathlib import Path


class NsaError(Exception):
    """Base of every error the core raises on purpose; the CLI prints it as one line."""


class InputError(NsaError, ValueError):
    """Bad input data: names the file (if any), the field and what was expected."""

    def __init__(self, message: str, *, path: str | Path | None = None, field: str | None = None):
        self.path = None if path is None else str(path)
        self.field = field
        prefix = ""
        if self.path:
            prefix += f"{self.path}: "
        if field:
            prefix += f"{field}: "
        super().__init__(prefix + message)


class ModelFileError(InputError):
    """A model or retarget file that is missing, truncated, tampered with or of another version."""


class NewerFileError(ModelFileError):
    """A file a newer nsa made (a later format or front end, an option or value this nsa does not
    know): not damaged, just unreadable here. A cache keeps it (``nsa.paths.own_copy``)."""


class DependencyError(NsaError, ImportError):
    """An optional system library or package is missing; the message says what to install."""


class OutputError(NsaError, FileExistsError):
    """An output path nsa refuses to write: it would replace a file or folder without ``--force``,
    or destroy a file nsa did not write, or it cannot be written at all. Names the path."""

    def __init__(self, message: str, *, path: str | Path | None = None):
        self.path = None if path is None else str(path)
        super().__init__(f"{self.path}: {message}" if self.path else message)


class UsageError(NsaError):
    """Options that contradict each other or the command: the CLI exits 2, like argparse."""
