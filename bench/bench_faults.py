"""Fault table: every fault injected at the packet level into the simulated chain of the rig's 18
servos, driven by the real dynamixel_sdk through the safety gate (in-process, virtual time, 60 Hz)
-> what was reported, how many frames to the safe state, the longest gap in the other servos'
goal stream, and the torque of every servo at the end.

    python bench/bench_faults.py [--md docs/results/fault_table.md]

"host killed" abandons the gate and backend mid-run (no stop runs, no packet is sent again), as
SIGKILL leaves them; tests/robot/test_kill.py does it for real to ``nsa replay`` on a pty.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path
from typing import Any, Callable

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._report import machine, report  # noqa: E402
from nsa.io.atomic import write_text  # noqa: E402
from robot.config import RigConfig, load_rig  # noqa: E402
from robot.dynamixel.backend import DynamixelBackend  # noqa: E402
from robot.safety import SafetyGate  # noqa: E402
from robot.simulated.chain import SimChain  # noqa: E402
from robot.simulated.fakeport import FakePortHandler  # noqa: E402

JAW, CHEEK, CORNER = 4, 11, 7
WARM, AFTER = 30, 120  # frames before the fault and after it


def _wave(rig: RigConfig, k: int) -> dict[str, float]:
    return {s.name: (s.min + s.max) / 2 + 0.3 * (s.max - s.min) * math.sin(2 * math.pi * 0.7 * k / rig.frame_rate + j)
            for j, s in enumerate(rig.servos)}


def _corrupt_all(chain: SimChain) -> None:
    for i in chain.servos:
        chain.corrupt_replies(i, 10**6)


FAULTS: list[tuple[str, Callable[[SimChain, FakePortHandler], None]]] = [
    ("silent servo (cheek_l, may go)", lambda c, p: c.vanish(CHEEK)),
    ("silent servo (jaw)", lambda c, p: c.vanish(JAW)),
    ("lost replies (jaw, 2 in a row)", lambda c, p: c.drop_replies(JAW, 2)),
    ("bad CRC, one servo (corner_l_pull)", lambda c, p: c.corrupt_replies(CORNER, 10**6)),
    ("bad CRC, every servo", lambda c, p: _corrupt_all(c)),
    ("every servo silent (bus down)", lambda c, p: [c.vanish(i) for i in c.servos]),
    # a busy host's tty layer hands every reply over late (the first id's reply late delays all)
    ("replies 40 ms late, 2 reads", lambda c, p: c.delay_replies(1, 0.040, count=2)),
    *[(f"hardware error {k} (jaw)", (lambda kind: lambda c, p: c.hardware_error(JAW, kind))(k))
      for k in ("input_voltage", "overheating", "encoder", "electrical_shock", "overload")],
    ("host stalls 300 ms", lambda c, p: c.advance_to(c.now + 0.3)),
    ("port closed", lambda c, p: p.ser.close()),
    ("host killed", lambda c, p: None),
]


def run_fault(rig: RigConfig, name: str, inject: Callable[[SimChain, FakePortHandler], None]) -> dict[str, Any]:
    chain = SimChain.from_rig(rig)
    port = FakePortHandler(chain, latency_ms=1.0)
    backend = DynamixelBackend(rig, port_handler=port, clock=lambda: chain.now)
    gate = SafetyGate(backend, rig, clock=lambda: chain.now, sleep=lambda dt: chain.advance_to(chain.now + dt))
    period = 1.0 / rig.frame_rate
    gate.start()
    k = 0

    def frame() -> None:
        nonlocal k
        start = chain.now
        gate.send(_wave(rig, k))
        gate.tick()
        k += 1
        chain.advance_to(max(chain.now, start + period))

    for _ in range(WARM):
        frame()
    chain.stats.reset_goal_gaps()
    t_fault = chain.now
    n_faults = len(gate.stats.faults)
    inject(chain, port)
    safe_at = None
    if name == "host killed":
        chain.advance_to(chain.now + 0.5)  # nobody sends anything any more
    else:
        for i in range(AFTER):
            frame()
            if safe_at is None and (gate.mode == "fault" or gate.degraded or backend.watchdog_recoveries):
                safe_at = i + 1
    events = gate.stats.faults[n_faults:]
    reported = "; ".join([f"{e.kind}/{e.servo or 'bus'} -> {e.action}: {e.message[:110]}" for e in events] +
                         [f"bus watchdog fired on {len(r['servos'])} servos after {r['silent_ms']:.0f} ms of silence: "
                          f"cleared, goals set where they stopped, re-armed" for r in backend.watchdog_recoveries])
    reported = reported or "nothing"
    stats = backend.bus.stats.as_dict() if backend.bus is not None else {}
    silent = {i for i in chain.servos if not chain.is_present(i)}
    gaps = [g for i, g in chain.stats.max_goal_gap.items() if i not in silent]
    if name != "host killed":
        gate.stop()
    line = backend.torque_report.line() if backend.torque_report else "no safe stop ran"
    servos = [chain.servo(i) for i in sorted(chain.servos)]  # brought up to the chain's clock
    stopped = [s.watchdog_fired_at - t_fault for s in servos if s.watchdog_fired_at is not None]
    on = [rig.servo_names[k] for k, s in enumerate(servos) if s.torque]
    return {"fault": name, "reported": reported, "frames_to_safe": safe_at if safe_at is not None else "-",
            "others_max_goal_gap_frames": round(max(gaps) / period, 2) if gaps and not name.startswith("host") else "-",
            "watchdog_stopped": f"{len(stopped)}/18 within {max(stopped) * 1000:.0f} ms" if stopped else "-",
            "torque_on_at_end": f"{len(on)}/18" + (f" ({', '.join(on)})" if 0 < len(on) < 18 else ""),
            "final_line": line,
            "counts": {k: v for k, v in stats.items() if k in ("timeouts", "corrupt", "alerts", "port_failures")}}


def markdown(rows: list[dict[str, Any]], rig: RigConfig) -> str:
    m = machine()
    out = ["# Fault table (issue 12)", "",
           "Made by `python bench/bench_faults.py --md docs/results/fault_table.md`: each fault injected at the "
           "packet level into the simulated chain of `config/rig.toml`'s 18 servos (1 Mbps, USB latency 1 ms), "
           f"driven by the real dynamixel_sdk through the safety gate at {rig.frame_rate:g} Hz on the chain's virtual "
           f"clock ({WARM} frames before the fault, {AFTER} after, then the safe stop). Bus watchdog "
           f"{rig.safety.bus_watchdog_ms:g} ms; `safety.fault_policy` and `safety.continue_without` as shipped. "
           f"Machine: {m['machine']}, {m['cores']} cores, Python {m['python']}, {m['when']}.", "",
           "Frames to safe: frames after the injection until the gate acted (fault latched, or the servo "
           "dropped from the show; for the stall, until the stopped servos were recovered). Goal gap: the longest gap between two goal writes to any servo still "
           "on the bus, in frames. Watchdog: servos whose own Bus Watchdog stopped them, and when (after the "
           "injection). Torque: servos still holding torque at the end (the watchdog stops a servo; it does "
           "not switch its torque off).", "",
           "| fault | reported | frames to safe | others' goal gap | watchdog stopped | torque on at end | final line |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['fault']} | {r['reported'].replace('|', '/')} | {r['frames_to_safe']} | "
                   f"{r['others_max_goal_gap_frames']} | {r['watchdog_stopped']} | {r['torque_on_at_end']} | "
                   f"{r['final_line']} |")
    out += ["", "Counts per servo id (timeouts, garbled replies, alerts) and port failures are in the JSON "
            "(`out/bench/faults.json`, key `counts`).", ""]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--md", help="write the table as Markdown here")
    ap.add_argument("--quick", action="store_true", help="(same run: it takes a few seconds)")
    ap.add_argument("--json", help="(unused; out/bench/faults.json is always written)")
    args = ap.parse_args(argv)
    logging.disable(logging.CRITICAL)  # the faults are the point: their log lines are in the table
    try:
        rig = load_rig()
        rows = [run_fault(rig, name, inject) for name, inject in FAULTS]
    finally:
        logging.disable(logging.NOTSET)
    out = report("faults", [{k: v for k, v in r.items() if k not in ("reported", "counts")} for r in rows],
                 {"faults": rows})
    if args.md:
        write_text(args.md, markdown(rows, rig))
    return out


if __name__ == "__main__":
    main()
