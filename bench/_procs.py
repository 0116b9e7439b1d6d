"""Processes beside a benchmark's `nsa` run: CPU hogs for the loaded rows, and the stats file the
run must leave (bench_latency, bench_mic, bench_stream)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any


class CpuHogs:
    """``with CpuHogs(n) as hogs:`` n busy loops run beside the body and are killed after it,
    however it ends; ``hogs.load`` is the 1-min load average at the start and at the end."""

    def __init__(self, n: int):
        self.n = int(n)
        self.procs: list[subprocess.Popen] = []
        self.load: list[float] = []

    def __enter__(self) -> "CpuHogs":
        self.procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(self.n)]
        self.load = [os.getloadavg()[0]]
        return self

    def __exit__(self, *exc: object) -> None:
        self.load.append(os.getloadavg()[0])
        for h in self.procs:
            h.kill()
            h.wait()

    @property
    def pids(self) -> set[int]:
        return {h.pid for h in self.procs}


def read_stats(path: Path, who: str, stderr: str) -> dict[str, Any]:
    """The stats JSON ``who`` (an `nsa` run) wrote at ``path``; a run that wrote none is an error
    quoting the end of its stderr."""
    if not path.is_file():
        raise RuntimeError(f"{who} wrote no stats file: {stderr[-800:]}")
    return json.loads(path.read_text())
