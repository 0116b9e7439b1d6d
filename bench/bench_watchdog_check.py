"""What the backend's read of every servo's Bus Watchdog (address 98) costs, and what it buys.

- wire: the read's wire time (budget model, 18 servos, Return Delay 0, USB latency 1 ms) at
  57 600 baud and 1 Mbps, and the rig's mean and worst frame with and without it;
- measured: the bus time per 60 Hz frame on the in-process chain (real dynamixel_sdk, virtual wire
  time), the check at its default rate against a check once in 100 s, alternating in one run;
- found: every servo's watchdog fired while the host kept sending (``SimChain.fire_watchdogs``)
  at evenly spread phases of the check's period; frames until the head moves again;
- budget (session 29): the worst frame before (every read due in one frame: the check counted in
  every frame) and after (the reads that can wait take turns), at 57 600 baud and 1 Mbps, at 60,
  100 and 120 Hz; the longest wait of the check, the bound on finding a stop, and the output
  rate nsa live picks for ``[output] rate_hz`` 120;
- deadline loop (session 29): nsa live's output loop (``DeadlineSender``) at 100 Hz on the
  in-process chain: goal-write intervals, reads postponed and cut, and how long after a stop the
  head moves again, at spread phases.

    python bench/bench_watchdog_check.py [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._report import report  # noqa: E402
import numpy as np  # noqa: E402

from nsa.cli import _bus_output_rate  # noqa: E402
from nsa.live.config import LiveConfig  # noqa: E402
from nsa.live.output import DeadlineSender, PlayoutSchedule  # noqa: E402
from robot.config import WATCHDOG_CHECK_HZ, RigConfig, load_rig  # noqa: E402
from robot.dynamixel.backend import DynamixelBackend  # noqa: E402
from robot.dynamixel.budget import bus_budget, read_transfer  # noqa: E402
from robot.dynamixel.tables import Reg  # noqa: E402
from robot.safety import SafetyGate  # noqa: E402
from robot.simulated.chain import SimChain  # noqa: E402
from robot.simulated.fakeport import FakePortHandler  # noqa: E402

BAUDS = (57_600, 1_000_000)


def with_check_rate(rig: RigConfig, hz: float) -> RigConfig:
    return dataclasses.replace(rig, bus=dataclasses.replace(rig.bus, state_rate_hz={**rig.bus.state_rate_hz,
                                                                                      "watchdog": hz}))


def wire_rows(rig: RigConfig) -> list[dict[str, Any]]:
    rows = []
    n = len(rig.servos)
    for baud in BAUDS:
        with_check = bus_budget(rig, baud, latency_ms=1.0)
        without = dataclasses.replace(with_check, transfers=tuple(t for t in with_check.transfers
                                                                  if t.name != "watchdog read"))
        t = read_transfer("watchdog read", WATCHDOG_CHECK_HZ, n, 1)
        rows.append({"baud": baud, "check_hz": WATCHDOG_CHECK_HZ,
                     "read_bytes": t.tx_bytes + t.rx_bytes,
                     "read_ms": round(1e3 * t.wire_s(baud, rig.bus.return_delay_us, 1.0), 3),
                     "mean_ms_without": round(without.mean_cycle_ms, 3), "mean_ms_with": round(with_check.mean_cycle_ms, 3),
                     "worst_ms_without": round(without.worst_cycle_ms, 3),
                     "worst_ms_with": round(with_check.worst_cycle_ms, 3),
                     "period_ms": round(with_check.period_ms, 3),
                     "max_frame_hz_without": round(without.max_frame_rate, 1),
                     "max_frame_hz_with": round(with_check.max_frame_rate, 1)})
    return rows


def _gate(rig: RigConfig) -> tuple[SafetyGate, SimChain]:
    chain = SimChain.from_rig(rig)
    be = DynamixelBackend(rig, port_handler=FakePortHandler(chain, latency_ms=1.0), clock=lambda: chain.now)
    return SafetyGate(be, rig, clock=lambda: chain.now, sleep=lambda s: chain.advance_to(chain.now + s)), chain


def _targets(rig: RigConfig, k: int) -> dict[str, float]:
    return {s.name: (s.min + s.max) / 2 + (s.max - s.min) * 0.4 * math.sin(2 * math.pi * 0.7 * k / rig.frame_rate + j)
            for j, s in enumerate(rig.servos)}


def bus_time(rig: RigConfig, frames: int, rounds: int) -> list[dict[str, Any]]:
    """Virtual bus time per frame (the chain's clock: wire time and latency timers), alternating."""
    out: dict[str, list[float]] = {"default": [], "off (0.01 Hz)": []}
    for _ in range(rounds):
        for label, hz in (("default", WATCHDOG_CHECK_HZ), ("off (0.01 Hz)", 0.01)):
            r = with_check_rate(rig, hz)
            gate, chain = _gate(r)
            period = 1.0 / r.frame_rate
            with gate:
                for k in range(frames):
                    t0 = chain.now
                    gate.send(_targets(r, k))
                    out[label].append(chain.now - t0)
                    chain.advance_to(max(chain.now, t0 + period))
    base = sum(out["off (0.01 Hz)"]) / len(out["off (0.01 Hz)"])
    return [{"check": label, "frames": len(v), "bus_ms_mean": round(1e3 * sum(v) / len(v), 3),
             "bus_ms_max": round(1e3 * max(v), 3), "ratio_to_off": round(sum(v) / len(v) / base, 4)}
            for label, v in out.items()]


def frames_to_move(rig: RigConfig, phases: int) -> dict[str, Any]:
    """Fire every watchdog at ``phases`` spread over one check period; frames until a goal moves."""
    per_check = rig.frame_rate / WATCHDOG_CHECK_HZ
    found = []
    for i in range(phases):
        gate, chain = _gate(rig)
        with gate:
            for k in range(30 + int(round(i * per_check / phases))):
                t0 = chain.now
                gate.send(_targets(rig, k))
                chain.advance_to(max(chain.now, t0 + 1.0 / rig.frame_rate))
            chain.fire_watchdogs()
            frozen = [chain.servo(s.id).get(Reg.GOAL_POSITION) for s in rig.servos]
            for m in range(1, 4 * int(per_check)):
                t0 = chain.now
                gate.send(_targets(rig, 1000 + m))
                chain.advance_to(max(chain.now, t0 + 1.0 / rig.frame_rate))
                if [chain.servo(s.id).get(Reg.GOAL_POSITION) for s in rig.servos] != frozen:
                    found.append(m)
                    break
            else:
                found.append(-1)
    return {"phases": phases, "frames_to_move": found, "max_frames": max(found),
            "bound_frames": math.ceil(per_check) + 2, "never": found.count(-1)}


def budget_rows(rig: RigConfig) -> list[dict[str, Any]]:
    """Before (every read due in one frame, session 28) and after (the reads that can wait take
    turns) in one table."""
    rows = []
    cfg = LiveConfig.load()
    for baud in BAUDS:
        r = dataclasses.replace(rig, bus=dataclasses.replace(rig.bus, baudrate=baud))
        for hz in (60.0, 100.0, 120.0):
            before = bus_budget(r, frame_rate=hz, postpone=False)
            after = bus_budget(r, frame_rate=hz)
            rows.append({"baud": baud, "frame_hz": hz, "period_ms": round(after.period_ms, 3),
                         "worst_ms_before": round(before.worst_cycle_ms, 3), "worst_ms_after": round(after.worst_cycle_ms, 3),
                         "fits_before": before.worst_cycle_ms <= before.period_ms,
                         "fits_after": after.worst_cycle_ms <= after.period_ms,
                         "max_hz_before": round(before.max_frame_rate, 1), "max_hz_after": round(after.max_frame_rate, 1),
                         "check_wait_ms": round(1e3 * after.wait_s("watchdog read"), 2),
                         "found_within_ms": round(1e3 * (after.found_within_s() or math.nan), 1)})
        old_hz = max(float(r.frame_rate), float(math.floor(bus_budget(r, frame_rate=cfg.output_hz,
                                                                      postpone=False).max_frame_rate)))
        rows.append({"baud": baud, "frame_hz": f"nsa live [output] {cfg.output_hz:g}",
                     "max_hz_before": old_hz if bus_budget(r, frame_rate=cfg.output_hz, postpone=False).worst_cycle_ms
                     > 1000.0 / cfg.output_hz else cfg.output_hz,
                     "max_hz_after": _bus_output_rate(cfg, r).output_hz})
    return rows


def deadline_loop(rig: RigConfig, phases: int, rate_hz: float = 100.0) -> dict[str, Any]:
    """nsa live's output loop at ``rate_hz`` on the in-process chain (virtual time): the goal
    writes' intervals, and ms from a stop (every watchdog fired, the host sending) to the first
    goal write that moves a servo, at ``phases`` spread over the check's period."""
    found, intervals, postponed, cut = [], [], 0, 0
    hi = np.array([s.max for s in rig.servos])
    lo = np.array([s.min for s in rig.servos])
    for i in range(phases):
        gate, chain = _gate(rig)
        t_stop = 1.0 + i / phases / WATCHDOG_CHECK_HZ
        schedule = PlayoutSchedule(1.0 / rig.frame_rate)
        sender = DeadlineSender(gate, rate_hz, schedule, clock=lambda: chain.now,
                                sleep=lambda s: chain.advance_to(chain.now + s))
        writes: list[float] = []
        state = {"k": 0, "n0": 0, "fired": None, "frozen": None, "moved": None}

        def poll() -> bool:
            now = chain.now
            n = chain.stats.packets["SYNC_WRITE"]
            if n > state["n0"]:
                writes.append(now)
                state["n0"] = n
            goals = [chain.servo(s.id).get(Reg.GOAL_POSITION) for s in rig.servos]
            if state["fired"] is None and now >= t_stop:
                chain.fire_watchdogs()   # (a servo that was moving sets its goal where it stops)
                state["fired"] = now
                state["frozen"] = [chain.servo(s.id).get(Reg.GOAL_POSITION) for s in rig.servos]
            elif state["fired"] is not None and state["moved"] is None and goals != state["frozen"]:
                state["moved"] = now
            while state["k"] <= now * rig.frame_rate:
                k = state["k"]
                schedule.put(k, (hi if (k // 40) % 2 == 0 else lo) if now < t_stop else hi, now)
                state["k"] += 1
            return now < t_stop + 0.6 and gate.fault is None
        with gate:
            sender.run(poll)
            postponed += gate.backend.reads_postponed
            cut += gate.backend.bus.stats.cut_reads
        intervals += np.diff(writes[10:]).tolist()
        found.append(math.nan if state["moved"] is None else 1e3 * (state["moved"] - state["fired"]))
    iv = 1e3 * np.array(intervals)
    bound = bus_budget(rig, frame_rate=rate_hz).found_within_s()
    return {"rate_hz": rate_hz, "phases": phases, "writes_timed": len(iv),
            "interval_ms_p50": round(float(np.median(iv)), 3), "interval_ms_max": round(float(iv.max()), 3),
            "reads_postponed": postponed, "cut_reads": cut, "found_ms": [round(f, 1) for f in found],
            "found_ms_max": round(float(np.nanmax(found)), 1), "bound_ms": round(1e3 * (bound or math.nan), 1),
            "never": int(np.isnan(found).sum())}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a short run")
    a = ap.parse_args(argv)
    logging.disable(logging.WARNING)   # one warning per recovery, by design: not the bench's output
    try:
        rig = load_rig()
        out = {"wire": report("watchdog_check_wire", wire_rows(rig)),
               "bus_time": report("watchdog_check_bus_time", bus_time(rig, 120 if a.quick else 600,
                                                                         1 if a.quick else 3))}
        found = frames_to_move(rig, 5 if a.quick else 15)
        out["found"] = report("watchdog_check_found", [found])
        out["budget"] = report("watchdog_check_budget", budget_rows(rig))
        loop = deadline_loop(rig, 4 if a.quick else 12)
        out["deadline_loop"] = report("watchdog_check_deadline_loop", [loop])
    finally:
        logging.disable(logging.NOTSET)
    if found["never"] or found["max_frames"] > found["bound_frames"]:
        raise SystemExit(f"bench_watchdog_check: a stop was found after {found['max_frames']} frames "
                         f"(bound {found['bound_frames']}), never {found['never']} times")
    if loop["never"] or loop["found_ms_max"] > loop["bound_ms"]:
        raise SystemExit(f"bench_watchdog_check: at {loop['rate_hz']:g} Hz a stop was found after "
                         f"{loop['found_ms_max']} ms (bound {loop['bound_ms']} ms), never {loop['never']} times")
    return out


if __name__ == "__main__":
    main()
