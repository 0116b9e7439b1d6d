"""The progress line: shown on a terminal, silent otherwise or when the CLI turned it off."""

from __future__ import annotations

import io

from nsa import progress


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_counts_on_a_terminal_and_stays_silent_elsewhere():
    progress.set_enabled(True)                # process-wide: an in-process `nsa … --json` turned it off
    out = Tty()
    with progress.Progress("training 3 models", 3, stream=out) as p:
        for _ in range(3):
            p.step()
    text = out.getvalue()
    assert "training 3 models: 1/3" in text and "3/3" in text and text.endswith("\n")
    pipe = io.StringIO()                      # not a terminal: nothing
    with progress.Progress("x", 3, stream=pipe) as p:
        p.step()
    assert pipe.getvalue() == ""
    progress.set_enabled(False)               # --json / -q
    try:
        quiet = Tty()
        with progress.Progress("x", 3, stream=quiet) as p:
            p.step()
        assert quiet.getvalue() == ""
    finally:
        progress.set_enabled(True)


def test_a_step_inside_a_showing_line_keeps_quiet_and_run_tasks_counts_in_order():
    from nsa.parallel import run_tasks

    progress.set_enabled(True)
    out, inner = Tty(), Tty()
    with progress.Progress("T3 folds", 2, stream=out) as p:
        with progress.Progress("training 4 models", 4, stream=inner) as q:
            q.step(4)
        p.step(2)
    assert inner.getvalue() == "" and "T3 folds: 2/2" in out.getvalue()
    with progress.Progress("after", 2, stream=inner) as p:   # the outer line closed: shown again
        p.step()
    assert "after: 1/2" in inner.getvalue()
    calls = [(pow, (2, k)) for k in range(6)]
    assert run_tasks(calls, 1, "x") == run_tasks(calls, 2, "x") == [1, 2, 4, 8, 16, 32]
