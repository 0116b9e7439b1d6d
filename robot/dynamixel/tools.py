"""``nsa servo scan|ping|calibrate|reboot``: the bus tools a head builder runs by hand. Those
that leave the servos limp (calibrate, reboot) end with the torque-off line of every safe stop."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any, Iterator

from robot.backend import TorqueReport
from robot.config import RigConfig
from robot.dynamixel.bus import DynamixelBus
from robot.dynamixel.calibration import (Calibration, ServoCalibration, calibration_path, load_calibration,
                                         save_calibration)
from robot.dynamixel.port import DEFAULT_LATENCY_MS, NsaPortHandler, open_port
from robot.dynamixel.checks import usb_latency_timer_ms
from robot.dynamixel.tables import HOST_BAUD_RATES, MODEL_BY_NUMBER, MODELS, Reg, model_name, model_spec
from robot.dynamixel.units import ServoUnits, signed
from robot.errors import CommError, RigConfigError, RobotError, SafetyError

log = logging.getLogger(__name__)


@contextmanager
def open_bus(rig: RigConfig, port: str | None = None, baud: int | None = None) -> Iterator[DynamixelBus]:
    name = port or rig.bus.port
    timer = usb_latency_timer_ms(name)
    handler = NsaPortHandler(name, DEFAULT_LATENCY_MS if timer is None else timer)
    handler.baudrate = int(baud or rig.bus.baudrate)
    open_port(handler, name)
    models = {s.id: model_spec(s.model) for s in rig.servos}
    bus = DynamixelBus(handler, models, names={s.id: s.name for s in rig.servos})
    try:
        yield bus
    finally:
        handler.closePort()


def scan(rig: RigConfig, port: str | None = None, baud: int | None = None) -> dict[str, Any]:
    """Broadcast PING; compare what answers with the rig. None at the baud: try the others."""
    with open_bus(rig, port, baud) as bus:
        baudrate = bus.port.getBaudRate()
        found = bus.broadcast_ping()
        elsewhere = None
        if not found:
            for b in HOST_BAUD_RATES:
                if b == baudrate:
                    continue
                log.info("no servo answers at %d baud; trying %d", baudrate, b)
                if bus.set_baudrate(b) and bus.broadcast_ping():
                    elsewhere = b
                    break
    by_id = {s.id: s for s in rig.servos}
    rows = []
    for i, (number, fw) in sorted(found.items()):
        s = by_id.get(i)
        want = MODELS[s.model].model_number if s else None
        rows.append({"id": i, "model_number": number, "model": model_name(number), "firmware": fw,
                     "servo": s.name if s else None, "expected_model": s.model if s else None,
                     "ok": s is not None and number == want})
    missing = [{"id": s.id, "servo": s.name, "model": s.model} for s in rig.servos if s.id not in found]
    return {"port": port or rig.bus.port, "baudrate": baudrate, "found": rows, "missing": missing,
            "found_at_other_baud": elsewhere, "ok": not missing and all(r["ok"] for r in rows)}


def ping(rig: RigConfig, port: str | None = None, baud: int | None = None, ids: list[int] | None = None,
         reboot: bool = False) -> dict[str, Any]:
    """PING each id (default: the rig's) with its round trip, hardware error and temperature;
    ``reboot`` clears hardware errors afterwards."""
    rows = []
    with open_bus(rig, port, baud) as bus:
        for i in ids or [s.id for s in rig.servos]:
            row: dict[str, Any] = {"id": i, "servo": bus.names.get(i)}
            t0, retries0 = time.monotonic(), bus.stats.retries
            try:
                # the bus's own tries: one reply lost (or late: a loaded host's tty worker hands a
                # USB adapter's or a pty's bytes over late) is not a servo gone ("check the cable")
                number = bus.ping(i)
            except CommError as e:
                row.update(ok=False, error=str(e), tries=1 + bus.stats.retries - retries0)
                rows.append(row)
                continue
            # the tries it took: a servo that answers only on a second try has a flaky cable or
            # connector, or a host that hands its bytes over late; the retries hide it otherwise
            row.update(ok=True, round_trip_ms=round((time.monotonic() - t0) * 1000, 3), model_number=number,
                       model=model_name(number), tries=1 + bus.stats.retries - retries0)
            if i not in bus.models and number in MODEL_BY_NUMBER:
                bus.models[i] = MODEL_BY_NUMBER[number]
            if i in bus.models:
                try:
                    row["hardware_error"] = bus.hardware_error(i)
                    row["temperature_c"] = bus.read(i, Reg.PRESENT_TEMPERATURE)
                except RobotError as e:
                    row["error"] = str(e)
            if reboot:
                row.update(_reboot_one(bus, i))
            rows.append(row)
    return {"port": port or rig.bus.port, "servos": rows, "ok": all(r["ok"] for r in rows)}


def _reboot_one(bus: DynamixelBus, dxl_id: int, wait_s: float = 2.0) -> dict[str, Any]:
    """REBOOT, then wait for the servo to answer again; it comes back with torque off and its
    hardware error cleared (unless the cause is still there)."""
    bus.reboot(dxl_id)
    t_end = time.monotonic() + wait_s
    while True:
        try:
            bus.ping(dxl_id, retries=0)
            break
        except CommError:
            if time.monotonic() > t_end:
                raise CommError(f"{bus.who(dxl_id)}: no answer within {wait_s:g} s of REBOOT; check its power",
                                servo=bus.names.get(dxl_id), servo_id=dxl_id, cause="timeout") from None
            time.sleep(0.05)
    out: dict[str, Any] = {"rebooted": True, "torque": bool(bus.read(dxl_id, Reg.TORQUE_ENABLE, raise_alert=False))}
    if dxl_id in bus.models:
        out["hardware_error"] = bus.hardware_error(dxl_id)
    return out


def reboot(rig: RigConfig, ids: list[int], port: str | None = None, baud: int | None = None) -> dict[str, Any]:
    """``nsa servo reboot --id N``: Protocol 2.0 REBOOT of each id (after a hardware error whose
    cause is found); says which came back clean and confirms their torque is off."""
    rows = []
    with open_bus(rig, port, baud) as bus:
        for i in ids:
            row: dict[str, Any] = {"id": i, "servo": bus.names.get(i)}
            try:
                row.update(_reboot_one(bus, i), ok=True)
            except RobotError as e:
                row.update(ok=False, error=str(e))
            row["ok"] = row["ok"] and not row.get("hardware_error")
            rows.append(row)
    names = [r["servo"] or f"id {r['id']}" for r in rows]
    off = [n for n, r in zip(names, rows) if r.get("torque") is False]
    report = TorqueReport(len(rows), tuple(off), tuple(n for n in names if n not in off))
    return {"port": port or rig.bus.port, "servos": rows, "torque_off": report.line(),
            "ok": all(r["ok"] for r in rows)}


def confirm_torque_off(bus: DynamixelBus, rig: RigConfig) -> TorqueReport:
    """Ask each servo of the rig whether its torque is off (an alerting status confirms too)."""
    off: list[str] = []
    left: list[str] = []
    for s in rig.servos:
        try:
            (off if not bus.read(s.id, Reg.TORQUE_ENABLE, raise_alert=False, retries=1) else left).append(s.name)
        except RobotError:
            left.append(s.name)
    return TorqueReport(len(rig.servos), tuple(off), tuple(left))


def calibrate(rig: RigConfig, port: str | None = None, baud: int | None = None, *, non_interactive: bool = False,
              write_eeprom: bool = False, output: str | Path | None = None,
              prompt: Callable[[str], str] = input) -> dict[str, Any]:
    """Torque off; record each servo's tick at neutral (and, interactively, at its two limits)
    to a calibration file beside the rig file. Non-interactive: the present pose is neutral."""
    path = Path(output) if output else calibration_path(rig)
    servos: dict[str, ServoCalibration] = {}
    advice: list[str] = []
    # a non-interactive run re-records neutral only: the MIN/MAX ticks an earlier (interactive)
    # calibration measured by hand are kept, not silently dropped
    earlier = _earlier_limit_ticks(path, rig) if non_interactive else {}
    with open_bus(rig, port, baud) as bus:
        for s in rig.servos:
            bus.ping(s.id)
        bus.broadcast_write(Reg.TORQUE_ENABLE, 0, model_spec(rig.servos[0].model))  # the user moves the parts

        def present(sid: int) -> int:
            return signed(bus.read(sid, Reg.PRESENT_POSITION), 4)

        def ask(question: str) -> None:
            try:
                prompt(question)
            except EOFError:
                report = confirm_torque_off(bus, rig)
                raise SafetyError(f"calibration stopped at the end of input (no terminal to answer on?): "
                                  f"nothing was written; {report.line()}; run it in a terminal, or with "
                                  f"--non-interactive to record the present pose as neutral") from None
            except KeyboardInterrupt:  # Ctrl-C, kill: end as every safe stop does, with the torque line
                raise SafetyError(f"calibration interrupted: nothing was written; "
                                  f"{confirm_torque_off(bus, rig).line()}") from None

        for s in rig.servos:
            if non_interactive:
                lo, hi = earlier.get(s.name, (None, None))
                servos[s.name] = ServoCalibration(s.id, present(s.id), lo, hi)
                continue
            ask(f"move {s.name} (id {s.id}) to its NEUTRAL pose, then press Enter ")
            neutral = present(s.id)
            ask(f"move {s.name} to its MIN ({s.min:+.2f} rad in the rig), then press Enter ")
            lo = present(s.id)
            ask(f"move {s.name} to its MAX ({s.max:+.2f} rad in the rig), then press Enter ")
            hi = present(s.id)
            servos[s.name] = ServoCalibration(s.id, neutral, lo, hi)
            units = ServoUnits.for_servo(s, model_spec(s.model), neutral)
            reach_lo, reach_hi = sorted((units.to_rad(lo), units.to_rad(hi)))
            if reach_hi - reach_lo < 0.02:  # narrowing the rig to this would freeze the part
                advice.append(f"{s.name}: MIN and MAX read the same position (ticks {lo} and {hi}): the part did "
                              f"not move between the prompts (Enter without moving it, or a loose horn); "
                              f"calibrate again")
            elif s.min < reach_lo - 0.02 or s.max > reach_hi + 0.02:
                advice.append(f"{s.name}: the rig allows {s.min:+.2f}..{s.max:+.2f} rad but the part only "
                              f"reaches {reach_lo:+.2f}..{reach_hi:+.2f}: narrow min/max in {rig.path}")
        baudrate = bus.port.getBaudRate()
        torque = confirm_torque_off(bus, rig)
    cal = Calibration(servos, baudrate=baudrate)
    save_calibration(cal, path)
    written = False
    if write_eeprom:
        from robot.dynamixel.backend import DynamixelBackend

        be = DynamixelBackend(rig, port=port or rig.bus.port, baudrate=baudrate, calibration=replace(cal, path=path),
                              write_eeprom=True, check_budget=False)
        be.connect()
        be.close()
        written = True
    kept = sorted(earlier)
    return {"calibration_file": str(path), "servos": {n: c.__dict__ for n, c in servos.items()},
            "advice": advice, "eeprom_written": written, "torque_off": torque.line(),
            "kept_limit_ticks": kept, "ok": True}


def _earlier_limit_ticks(path: Path, rig: RigConfig) -> dict[str, tuple[int, int]]:
    """The measured MIN/MAX ticks of each servo in an existing calibration file (none if absent)."""
    if not path.exists():
        return {}
    try:
        cal = load_calibration(path, rig)
    except RigConfigError as e:
        raise RigConfigError(f"{e}; the earlier calibration holds MIN/MAX ticks a non-interactive run would "
                             f"keep: fix or remove the file first") from e
    return {n: (c.min_tick, c.max_tick) for n, c in cal.servos.items()
            if c.min_tick is not None and c.max_tick is not None}


def _tries_note(row: dict[str, Any]) -> str:
    """A ping that needed more than one try says so: it is how a flaky cable shows."""
    if row.get("tries", 1) <= 1:
        return ""
    return (f"  (answered on try {row['tries']}: {row['tries'] - 1} reply lost or late; the round trip counts "
            f"the wait; if it repeats, check this servo's cable and connectors)")


def format_result(action: str, res: dict[str, Any]) -> str:
    if action == "scan":
        lines = [f"{res['port']} at {res['baudrate']} baud: {len(res['found'])} servo(s)"]
        for r in res["found"]:
            tag = "ok" if r["ok"] else (f"rig expects {r['expected_model']}" if r["servo"] else "not in the rig")
            lines.append(f"  id {r['id']:3d}  {r['model']:<12} fw {r['firmware']:<3}  {r['servo'] or '-':<16} {tag}")
        for m in res["missing"]:
            lines.append(f"  id {m['id']:3d}  MISSING {m['servo']} ({m['model']})")
        if res["found_at_other_baud"]:
            lines.append(f"  servos answer at {res['found_at_other_baud']} baud instead: use --baud "
                         f"{res['found_at_other_baud']} or set [bus].baudrate")
        return "\n".join(lines)
    if action == "ping":
        return "\n".join(f"  id {r['id']:3d}  {r.get('servo') or '-':<16} " +
                         (f"{r['model']:<12} {r['round_trip_ms']:.2f} ms  hw error 0x{r.get('hardware_error', 0):02X}  "
                          f"{r.get('temperature_c', '?')} degC" + _tries_note(r) if r["ok"] else r["error"])
                         for r in res["servos"])
    if action == "calibrate":
        lines = [f"calibration written to {res['calibration_file']}"]
        lines += [f"  {n:<16} neutral tick {c['neutral_tick']}" for n, c in res["servos"].items()]
        if res.get("kept_limit_ticks"):
            lines.append(f"  MIN/MAX ticks kept from the earlier calibration for {len(res['kept_limit_ticks'])} "
                         f"servo(s); neutral re-recorded (run without --non-interactive to measure them again)")
        lines += [f"  advice: {a}" for a in res["advice"]]
        if res["eeprom_written"]:
            lines.append("  EEPROM: limits, Return Delay Time and Operating Mode written")
        return "\n".join(lines + [res["torque_off"]])
    if action == "reboot":
        return "\n".join([f"  id {r['id']:3d}  {r.get('servo') or '-':<16} " +
                          (f"rebooted, hw error 0x{r.get('hardware_error', 0):02X}" if "rebooted" in r else r["error"])
                          for r in res["servos"]] + [res["torque_off"]])
    packets = ", ".join(f"{n} {kind}" for kind, n in sorted(res["packets"].items())) or "no packets"
    return f"served {res['port']}: {packets}"  # simulate (robot.simulated.pty.serve)
