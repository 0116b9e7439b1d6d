"""Run the ``nsa`` CLI with the audio feed time-stamped, for bench_latency.py; or measure what the
machine itself allows a real-time process (``--floor``).

    python bench/_live_probe.py STAMPS.json live --input-file clip.wav --realtime ...
    python bench/_live_probe.py --floor FLOOR.json [--cpu K]     (until SIGTERM)
    python bench/_live_probe.py --rt-scan RT.json                (until SIGTERM)

``--floor``: a SCHED_FIFO process (one above the output process's priority), pinned to CPU K,
that sleeps 2 ms at a time and logs how late it wakes, with the CPU time the hypervisor stole
from CPU K (/proc/stat, sampled every 0.1 s): the floor under any real-time design on this
machine, at the same moments as the live run's bus packets. One per CPU: a vCPU the host
deschedules stalls only what runs on it.

``--rt-scan``: at normal priority, every 0.5 s, every real-time thread on the machine (policy
FIFO/RR) with the CPU time it used: which other real-time processes ran during the run (the
machine is shared; their tests start output processes at the same priority).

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


FLOOR_PERIOD_S = 0.002
FLOOR_PRIORITY = 31   # just above nsa.live.output_process.CHILD_PRIORITY: it never waits for it
STEAL_EVERY_S = 0.1


def _steal_ticks(cpu: int | None = None) -> int:
    """Steal ticks of the machine (cpu None) or of one CPU, from /proc/stat."""
    want = "cpu" if cpu is None else f"cpu{cpu}"
    with open("/proc/stat") as f:
        for line in f:
            parts = line.split()
            if parts[0] == want:
                return int(parts[8])
    return 0


def floor(out_path: str, cpu: int | None = None) -> int:
    import os
    import signal

    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FLOOR_PRIORITY))
        fifo = True
    except (AttributeError, OSError):
        fifo = False
    tick = os.sysconf("SC_CLK_TCK")
    steal0, t0 = _steal_ticks(), time.monotonic()
    late: list[float] = []
    stalls: list[tuple[float, float]] = []   # (monotonic s, ms late) of wake-ups > 5 ms late
    steal = [(t0, _steal_ticks(cpu) / tick)]  # (monotonic s, s stolen from this CPU so far)
    while not stop["now"]:
        t = time.monotonic()
        time.sleep(FLOOR_PERIOD_S)
        d = time.monotonic() - t - FLOOR_PERIOD_S
        late.append(d)
        if d > 0.005:
            stalls.append((t, 1e3 * d))
        if t - steal[-1][0] >= STEAL_EVERY_S:
            steal.append((time.monotonic(), _steal_ticks(cpu) / tick))
    with open(out_path, "w") as f:
        json.dump({"fifo": fifo, "cpu": cpu, "seconds": time.monotonic() - t0, "late_s": late, "stalls": stalls,
                   "steal_s": (_steal_ticks() - steal0) / tick, "cpu_steal": steal}, f)
    return 0


RT_SCAN_S = 0.5


def rt_scan(out_path: str) -> int:
    import os
    import signal

    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    samples: list[tuple[float, list[tuple[int, int, int, int, str]]]] = []
    cmd: dict[int, str] = {}
    while not stop["now"]:
        t = time.monotonic()
        seen = []
        for pid in os.listdir("/proc"):
            if not pid.isdigit():
                continue
            try:
                for tid in os.listdir(f"/proc/{pid}/task"):
                    with open(f"/proc/{pid}/task/{tid}/stat") as f:
                        st = f.read()
                    rest = st[st.rindex(")") + 2:].split()
                    policy, rtprio = int(rest[38]), int(rest[37])
                    if policy in (1, 2):   # SCHED_FIFO, SCHED_RR
                        if int(pid) not in cmd:
                            with open(f"/proc/{pid}/cmdline", "rb") as f:
                                cmd[int(pid)] = f.read().replace(b"\0", b" ").decode(errors="replace")[:160]
                        seen.append((int(pid), int(tid), int(rest[1]), rtprio, int(rest[11]) + int(rest[12])))
            except (OSError, ValueError, IndexError):
                continue
        samples.append((t, seen))
        time.sleep(max(0.0, RT_SCAN_S - (time.monotonic() - t)))
    with open(out_path, "w") as f:
        json.dump({"samples": samples, "cmdline": {str(k): v for k, v in cmd.items()},
                   "ticks_per_s": os.sysconf("SC_CLK_TCK")}, f)
    return 0


def main(argv: list[str]) -> int:
    if argv[:1] == ["--rt-scan"]:
        return rt_scan(argv[1])
    if argv[:1] == ["--floor"]:
        return floor(argv[1], int(argv[3]) if argv[2:3] == ["--cpu"] else None)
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
