"""Bus benchmark: the real dynamixel_sdk driving the simulated chain of the rig's 18 servos.

- cycle: wall time and CPU per 60 Hz frame (safety gate + DynamixelBackend + SDK), on the
  in-process chain (virtual wire time) and on a pty chain served by another process (real time);
- wire: bytes per cycle and wire time at 57 600, 1 M and 4 M baud, the budget model against the
  chain's measured accounting;
- missing reply: what one absent servo costs per read, the stock SDK PortHandler (busy-polls
  for 2 x 16 ms + 2 ms) against NsaPortHandler (USB latency timer 1 ms, sleeps in select);
- silent servo: one servo stops answering mid-run; the longest gap in the other servos' goal
  stream, measured at the simulated bus (in-process on virtual time, and on a pty in real time).

    python bench/bench_bus.py [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._report import report  # noqa: E402
from robot.config import RigConfig, load_rig  # noqa: E402
from robot.dynamixel.backend import DynamixelBackend  # noqa: E402
from robot.dynamixel.budget import bus_budget  # noqa: E402
from robot.safety import SafetyGate  # noqa: E402
from robot.simulated.chain import SimChain  # noqa: E402
from robot.simulated.fakeport import FakePortHandler  # noqa: E402


def _targets(rig: RigConfig, k: int) -> dict[str, float]:
    return {s.name: (s.min + s.max) / 2 + (s.max - s.min) * 0.4 * math.sin(2 * math.pi * 0.7 * k / rig.frame_rate + j)
            for j, s in enumerate(rig.servos)}


def _in_process(rig: RigConfig, frames: int, baud: int | None = None) -> dict[str, Any]:
    chain = SimChain.from_rig(rig, baud)
    port = FakePortHandler(chain, latency_ms=1.0)
    be = DynamixelBackend(rig, baudrate=baud, port_handler=port, clock=lambda: chain.now, check_budget=False)
    gate = SafetyGate(be, rig, clock=lambda: chain.now, sleep=lambda s: chain.advance_to(chain.now + s))
    period = 1.0 / rig.frame_rate
    wall, cpu, bus = [], [], []
    with gate:
        w0, b0 = chain.stats.wire_time_s, chain.stats.bytes_in + chain.stats.bytes_out
        for k in range(frames):
            t_frame = chain.now
            c, w = time.process_time(), time.perf_counter()
            gate.send(_targets(rig, k))
            wall.append(time.perf_counter() - w)
            cpu.append(time.process_time() - c)
            bus.append(chain.now - t_frame)
            chain.advance_to(t_frame + period)
        wire = chain.stats.wire_time_s - w0
        nbytes = chain.stats.bytes_in + chain.stats.bytes_out - b0
    return {"wall": wall, "cpu": cpu, "bus": bus, "wire_s_per_frame": wire / frames, "bytes_per_frame": nbytes / frames}


def _pty(rig: RigConfig, frames: int) -> dict[str, Any]:
    """The chain in another process (``nsa servo simulate``), this process paced at 60 Hz."""
    proc = subprocess.Popen([sys.executable, "-m", "nsa.cli", "-q", "servo", "simulate", "--duration", "600"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    try:
        line = proc.stdout.readline()
        path = line.split(" at ")[1].split(" ")[0]
        # a pty has no USB latency timer; the default 16 ms reply margin absorbs the scheduling of
        # the serving process on a busy machine (a real servo is never descheduled)
        be = DynamixelBackend(rig, port=path)
        gate = SafetyGate(be, rig)
        period = 1.0 / rig.frame_rate
        wall, cpu = [], []
        with gate:
            t_next = time.monotonic()
            for k in range(frames):
                c, w = time.process_time(), time.perf_counter()
                gate.send(_targets(rig, k))
                wall.append(time.perf_counter() - w)
                cpu.append(time.process_time() - c)
                t_next += period
                time.sleep(max(0.0, t_next - time.monotonic()))
        return {"wall": wall, "cpu": cpu, "faults": len(gate.stats.faults)}
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def _missing_reply_cost(rig: RigConfig, tries: int) -> list[dict[str, Any]]:
    from dynamixel_sdk import PacketHandler, PortHandler

    from robot.dynamixel.port import NsaPortHandler
    from robot.simulated.pty import PtyChain

    rows = []
    with PtyChain(SimChain.from_rig(rig)) as pty:
        for label, handler in (("dynamixel_sdk PortHandler", PortHandler(pty.path)),
                               ("NsaPortHandler, latency 1 ms", NsaPortHandler(pty.path, latency_ms=1.0))):
            handler.openPort()
            handler.setBaudRate(1_000_000)
            ph = PacketHandler(2.0)
            wall, cpu = [], []
            for _ in range(tries):
                c, w = time.process_time(), time.perf_counter()
                ph.ping(handler, 99)  # no servo 99: the wait runs to its timeout
                wall.append(time.perf_counter() - w)
                cpu.append(time.process_time() - c)
            handler.closePort()
            rows.append({"port handler": label, "wait_ms": 1e3 * sum(wall) / tries,
                         "cpu_ms": 1e3 * sum(cpu) / tries})
    base = rows[0]
    for r in rows:
        r["wait_ratio"] = r["wait_ms"] / base["wait_ms"]
        r["cpu_ratio"] = r["cpu_ms"] / base["cpu_ms"] if base["cpu_ms"] else float("nan")
    return rows


def _silent_servo(rig: RigConfig, servo: str | None, realtime: bool, frames: int) -> dict[str, Any]:
    """Play ``frames`` frames, silence ``servo`` after a third of them (None: the same run with no
    fault, the baseline); the longest gap between two goal writes reaching any other servo, as the
    chain saw them."""
    from robot.simulated.pty import PtyChain

    chain = SimChain.from_rig(rig)
    sid = rig.servo(servo).id if servo else -1
    period = 1.0 / rig.frame_rate
    pty = PtyChain(chain).start() if realtime else None
    try:
        if pty is not None:
            # real time; a pty has no USB latency timer, so reply timeouts keep the SDK's 16 ms
            # margin (as for an FTDI adapter left at its default): a missing reply costs ~66 ms
            be = DynamixelBackend(rig, port=pty.path)
            clock, sleep = time.monotonic, time.sleep
        else:
            port = FakePortHandler(chain, latency_ms=1.0)
            be = DynamixelBackend(rig, port_handler=port, clock=lambda: chain.now)
            clock, sleep = (lambda: chain.now), (lambda s: chain.advance_to(chain.now + s))
        gate = SafetyGate(be, rig, clock=clock, sleep=sleep)
        overruns, detected = 0, None
        with gate:
            t_next = clock()
            for k in range(frames):
                if k == frames // 3:
                    chain.stats.reset_goal_gaps()
                    if servo:
                        chain.vanish(sid)
                t0 = clock()
                gate.send(_targets(rig, k))
                if k >= frames // 3 and detected is None and (gate.degraded or gate.mode == "fault"):
                    detected = k - frames // 3 + 1
                t_next += period
                overruns += clock() - t0 > period
                if clock() < t_next:
                    sleep(t_next - clock())
        gaps = [g for i, g in chain.stats.max_goal_gap.items() if i != sid]
        return {"chain": "pty, real time" if realtime else "in-process, virtual time", "silent servo": servo or "none (baseline)",
                "frames after": frames - frames // 3, "others_max_gap_ms": 1e3 * max(gaps),
                "others_max_gap_frames": max(gaps) / period, "frames_to_detect": detected,
                "action": "continue (degraded)" if gate.degraded else (gate.fault.action if gate.fault else "-"),
                "overruns": overruns}
    finally:
        if pty is not None:
            pty.stop()


def _stats(xs: list[float]) -> tuple[float, float, float]:
    s = sorted(xs)
    return 1e3 * sum(s) / len(s), 1e3 * s[len(s) // 2], 1e3 * s[min(len(s) - 1, int(0.99 * len(s)))]


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a short run")
    ap.add_argument("--out", default="out/bench")
    args = ap.parse_args(argv)
    logging.disable(logging.WARNING)  # start-up advice about the simulated EEPROM, not news here
    rig = load_rig()
    frames = 120 if args.quick else 600
    period_ms = 1e3 / rig.frame_rate

    cycle_rows = []
    runs = {"in-process": _in_process(rig, frames), "pty (other process)": _pty(rig, frames // 2)}
    for name, r in runs.items():
        mean, p50, p99 = _stats(r["wall"])
        cmean, _, _ = _stats(r["cpu"])
        row = {"chain": name, "servos": len(rig.servos), "frames": len(r["wall"]), "wall_mean_ms": mean,
               "wall_p50_ms": p50, "wall_p99_ms": p99, "cpu_mean_ms": cmean, "cpu_share_of_period": cmean / period_ms}
        if "bus" in r:
            row["bus_virtual_mean_ms"] = _stats(r["bus"])[0]
        if "faults" in r:
            row["faults"] = r["faults"]
        cycle_rows.append(row)
    cycle = report("bus_cycle", cycle_rows, {"frame_rate": rig.frame_rate, "note": "machine shared; timings pessimistic"},
                   out_dir=args.out)

    wire_rows = []
    for baud in (57_600, 1_000_000, 4_000_000):
        model = bus_budget(rig, baud, latency_ms=1.0)
        fast = dataclasses.replace(rig, bus=dataclasses.replace(rig.bus, baudrate=baud))
        measured = _in_process(fast, 60 if args.quick else 180, baud)
        row = model.row()
        row.update(measured_bytes_per_frame=round(measured["bytes_per_frame"], 1),
                   measured_wire_ms_per_frame=round(1e3 * measured["wire_s_per_frame"], 3),
                   measured_utilisation=round(1e3 * measured["wire_s_per_frame"] / period_ms, 4))
        wire_rows.append(row)
    wire = report("bus_wire", wire_rows, {"note": "model: 10 bits/byte, RDT 0, USB latency 1 ms per read transfer"},
                  out_dir=args.out)

    missing = report("bus_missing_reply", _missing_reply_cost(rig, 5 if args.quick else 20),
                     {"note": "ping to an absent id on a pty chain; CPU of this process"}, out_dir=args.out)
    n = 120 if args.quick else 360
    silent = report("bus_silent_servo", [_silent_servo(rig, servo, realtime, n) for realtime in (False, True)
                                         for servo in (None, "cheek_l", "jaw")],
                    {"note": "goal gaps measured at the simulated bus; machine shared (under load)"}, out_dir=args.out)
    return {"cycle": cycle, "wire": wire, "missing_reply": missing, "silent_servo": silent}


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
