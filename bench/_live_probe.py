"""Run the ``nsa`` CLI with the audio feed time-stamped, for bench_latency.py.

    python bench/_live_probe.py STAMPS.json live --input-file clip.wav --realtime ...

Every block an audio source writes into its ring buffer is logged as (CLOCK_MONOTONIC seconds,
samples written so far) and the log is written to STAMPS.json when the command returns. The
clock is the one the benchmark time-stamps bus packets with in its own process
(``time.monotonic`` is CLOCK_MONOTONIC, system-wide on Linux), so audio feed and bus writes are
on one time line. Nothing else about the command changes.
"""

from __future__ import annotations

import json
import sys
import time

from nsa.live import ring


def main(argv: list[str]) -> int:
    stamps_path, cli_argv = argv[0], argv[1:]
    stamps: list[tuple[float, int]] = []
    write = ring.RingBuffer.write

    def stamped_write(self: ring.RingBuffer, block):  # type: ignore[no-untyped-def]
        t = time.monotonic()
        ok = write(self, block)
        stamps.append((t, self._write if ok else -1))
        return ok

    ring.RingBuffer.write = stamped_write  # type: ignore[method-assign]
    from nsa.cli import main as cli_main

    t_start = time.monotonic()
    try:
        return cli_main(cli_argv)
    finally:
        with open(stamps_path, "w") as f:
            json.dump({"process_start": t_start, "blocks": stamps}, f)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
