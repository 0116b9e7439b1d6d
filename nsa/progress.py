"""Progress of long steps (building a corpus, training the models of a bank, an evaluation's
folds) on stderr: one line rewritten in place, shown only when stderr is a terminal and the
command's output is not JSON on stdout or silenced with -q (``set_enabled``, called by the CLI).
While one line is showing, a step inside it (the models a fold trains) keeps quiet, so the
outer count is not overwritten; worker processes keep quiet too (``nsa.parallel``)."""

from __future__ import annotations

import sys
import time
from typing import TextIO

_enabled = True
_showing = 0   # progress lines open in this process


def set_enabled(on: bool) -> None:
    global _enabled
    _enabled = bool(on)


class Progress:
    """``with Progress("training 32 models", 32) as p: ... p.step() ...``"""

    def __init__(self, label: str, total: int, stream: TextIO | None = None):
        self.label, self.total, self.done = label, int(total), 0
        self.stream = stream or sys.stderr
        self.on = _enabled and not _showing and self.total > 1 and \
            bool(getattr(self.stream, "isatty", lambda: False)())
        self._t0 = time.perf_counter()

    def step(self, n: int = 1) -> None:
        self.done += n
        if not self.on:
            return
        el = time.perf_counter() - self._t0
        left = el / self.done * (self.total - self.done) if self.done else float("nan")
        self.stream.write(f"\r{self.label}: {self.done}/{self.total} ({el:.0f} s, ~{left:.0f} s left)  ")
        self.stream.flush()

    def __enter__(self) -> Progress:
        global _showing
        _showing += self.on
        return self

    def __exit__(self, *exc: object) -> None:
        global _showing
        _showing -= self.on
        if self.on and self.done:
            self.stream.write("\n")
            self.stream.flush()
