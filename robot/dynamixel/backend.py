"""DynamixelBackend: the Backend protocol over a Dynamixel Protocol 2.0 bus (dynamixel_sdk).

Per frame: one SYNC_WRITE of goal positions, then whatever state reads fall due at the rates of
``[bus].state_rate_hz`` (position block: present current, velocity and position; temperature
block: input voltage and temperature). ``read_state`` returns the latest values read (at most
one read period old) and leaves out servos that have gone from the bus. Hardware errors show in
``ServoState.hardware_error`` (seen through the alert bit of any status packet); the safety gate
acts on them.

Faults at the wire never stall the frame: a servo whose reply does not come (or comes garbled) is
taken out of the group reads at once and probed with one PING per frame, only when the frame has
time left; after ``SUSPECT_PROBES`` failed probes it is declared gone (a CommError from the next
``read_state``, saying timeout or garbled replies), and looked for again every ``REPROBE_S``. A
group read that no servo answers is a bus-wide failure, reported as such.

Bus Watchdog (X series, address 98): armed at connect on every servo (``safety.bus_watchdog_ms``),
fed by the goal stream, cleared on a clean stop. If the host is silent longer (it stalled), the
next frame finds the servos that stopped, clears their watchdog, sets their goal to where they
stopped and re-arms it: the e-Manual's rule is that goals are refused until it is cleared.
Servos also stop while the host saw no silence of its own (its packets reached them late: a USB
adapter's latency timer, a hub, a loaded pty's tty worker), and nothing in the goal stream says so:
a refused SYNC_WRITE has no status packet (the SDK's ``txPacket`` returns success), and a read's
status packet carries only the hardware-alert bit. So address 98 is read like the state blocks, at
``[bus].state_rate_hz.watchdog`` (``WATCHDOG_CHECK_HZ`` when absent), and a stop it finds is
recovered the same way.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from robot.backend import SafeExit, ServoState, TorqueReport
from robot.config import WATCHDOG_CHECK_HZ, RigConfig, ServoConfig
from robot.dynamixel.budget import POSTPONE_MAX, READ_MARGIN_S, bus_budget, read_transfer, recovery_transfers
from robot.dynamixel.bus import ALERT_BIT, Bus, DynamixelBus, SyncResult
from robot.dynamixel.calibration import Calibration, calibration_path, load_calibration
from robot.dynamixel.checks import Advice, latency_advice, usb_latency_timer_ms
from robot.dynamixel.port import DEFAULT_LATENCY_MS, NsaPortHandler, open_port
from robot.dynamixel.sdk import PortHandler
from robot.dynamixel.tables import (BUS_WATCHDOG_FIRED, BUS_WATCHDOG_MAX, BUS_WATCHDOG_UNIT_MS, EEPROM_END,
                                    HOST_BAUD_RATES, OPERATING_MODES, ModelSpec, Reg, model_name, model_spec)
from robot.dynamixel.units import ServoUnits, signed
from robot.errors import CommError, RigConfigError, RobotError, ServoFaultError, UnknownServoError

log = logging.getLogger(__name__)

LIMIT_MARGIN_RAD = math.radians(2.0)  # EEPROM limits sit this far outside the rig's (a backstop)
PROFILE_HEADROOM = 1.25               # Profile Velocity above the gate's cap: bounds a runaway only
SUSPECT_PROBES = 2                    # failed single PINGs (one per frame) before a servo is declared gone
REPROBE_S = 1.0                       # how often a servo that has gone is looked for again
BUS_DOWN_READS = 2                    # consecutive group reads with no servo answering: the bus is down
# ... and they span this long (s): a host's tty layer that hands the replies over late for a
# moment (a normal-priority kernel worker: 25-45 ms beside two CPU hogs, a 117 ms stall seen in
# one tick, docs/results/latency.md) is not a bus that went down. Two reads alone were ~20 ms
# with a 1 ms USB latency timer: the show stopped on servos that had answered.
BUS_DOWN_S = 0.15
PROBE_WAIT_MAX = 4                    # frames a suspect waits for a frame with time for its PING
# At connect every reply is waited for at least this long once the servos have answered PING
# (a servo that missed its PINGs while others answered gets one more, waited for so): a loaded
# host's tty layer hands replies over late (its kworker at normal priority, a hypervisor that
# takes the CPUs ~100 ms at a time: PING round trips up to 137 ms beside two CPU hogs, session 28;
# "did not answer PING" and "read min_position_limit failed: no status packet after 3 tries"
# refused starts whose servos were all there). Connect is not on the frame's clock: only a reply
# that does not come costs the wait; the first PINGs are not patient, so a wrong baud or a servo
# that is not there is found as fast as before (a missing one 0.5 s later).
CONNECT_REPLY_WAIT_S = 0.5
# So every start-up transfer (the checks' reads, the EEPROM, Profile Velocity and watchdog writes,
# enable_torque's read and two writes per servo) fails no sooner than its tries x this wait: with
# the bus's 3 tries, a servo that does not answer fails 1.5 s into the transfer; a reply that
# comes later than that three times running is a failed start (every servo's torque off first).
# No goal written for this many rig frames: the last goals go out again (keep_alive).
KEEP_ALIVE_FRAMES = 0.9
# A group read given a deadline (``set_read_deadline``: the next goal write) starts only if its
# wire time plus READ_MARGIN_S fits before it; else it waits for a frame with time, up to
# POSTPONE_MAX of its own periods overdue (robot.dynamixel.budget: the bus budget plays the same
# rule to say how long a read that can wait is held back).

# ``marks`` of the last write_targets call (clock seconds; NaN: not done): when the goal
# SYNC_WRITE was handed to the port and returned, when each group read (or the part of it in
# this frame) started and ended, the PING probe; and how each read went (READ_OK, READ_CUT: the
# deadline came with replies still to come, it stays open; READ_MISSING: a reply did not come
# within its timeout; READ_POSTPONED: no time to start it); io_max: the longest single call into
# the serial port in it (s; a call blocked in the kernel's tty layer); writes: goal SYNC_WRITEs
# sent since connect, this one included (to match a write with its arrival at the bus); io_wait:
# the time the frame spent waiting for bytes to arrive.
MARKS = ("write0", "write1", "position0", "position1", "position", "temperature0", "temperature1",
         "temperature", "watchdog0", "watchdog1", "watchdog", "probe0", "probe1", "io_max", "writes", "io_wait")
READ_OK, READ_CUT, READ_MISSING, READ_POSTPONED = 0.0, 1.0, 2.0, 3.0
_NO_MARKS = [math.nan] * len(MARKS)


def bus_watchdog_units(ms: float) -> int:
    """Bus Watchdog register value for ``ms`` (rounded up to its 20 ms unit, at least 1)."""
    return min(BUS_WATCHDOG_MAX, max(1, math.ceil(ms / BUS_WATCHDOG_UNIT_MS - 1e-9)))


def _start_failed(e: CommError, done: str) -> CommError:
    """The one line of a failed start: what failed, then what was done about the torque."""
    return CommError(f"{e}; the start failed: {done}", servo=e.servo, servo_id=e.servo_id,
                     register=e.register, kind=e.kind or "comm", cause=e.cause)


class DynamixelBackend(SafeExit):
    """The rig's servos on one Dynamixel bus.

    ``port``/``baudrate`` default to ``[bus]`` of the rig; ``calibration`` is a Calibration, a
    path, or None for ``<rig>.calibration.json`` beside the rig file when it exists (else the
    horns are taken as centred). ``port_handler`` replaces the serial port (the simulated
    chain's) and ``bus`` the whole bus (the bus-level fake). ``latency_ms`` overrides the USB
    latency timer read from sysfs (reply timeouts use 16 ms where it is unknown). ``write_eeprom``
    writes Return Delay Time, Operating Mode and position limits (torque off) instead of only
    advising; ``check_budget`` refuses a frame rate the bus cannot carry. ``advice`` lists what
    the start-up checks found.
    """

    def __init__(self, rig: RigConfig, port: str | None = None, baudrate: int | None = None,
                 calibration: Calibration | str | Path | None = None, *, port_handler: PortHandler | None = None,
                 bus: Bus | None = None,
                 clock: Callable[[], float] = time.monotonic, latency_ms: float | None = None, retries: int = 2,
                 write_eeprom: bool = False, check_budget: bool = True, sysfs_root: str | Path = "/sys"):
        self.rig = rig
        self.port_name = port or (port_handler.port_name if port_handler is not None else rig.bus.port)
        self.baudrate = int(baudrate or rig.bus.baudrate)
        self.clock = clock
        self.retries = retries
        self.write_eeprom = write_eeprom
        self.check_budget = check_budget
        self.sysfs_root = sysfs_root
        self._port_handler = port_handler
        self._given_bus = bus
        self._latency_ms = latency_ms
        self._budget_latency_ms = 0.0
        where = str(rig.path or "rig config")
        self.specs: dict[str, ModelSpec] = {s.name: model_spec(s.model, f"{where}: servo {s.name!r}.model")
                                            for s in rig.servos}
        self.ids = {s.name: s.id for s in rig.servos}
        self.names_by_id = {s.id: s.name for s in rig.servos}
        self.calibration = self._load_calibration(calibration)
        self.units = {s.name: ServoUnits.for_servo(s, self.specs[s.name],
                                                   self.calibration.servos[s.name].neutral_tick
                                                   if self.calibration and s.name in self.calibration.servos else None)
                      for s in rig.servos}
        self.tick_limits = {n: self._tick_range(n) for n in rig.servo_names}
        self.advice: list[Advice] = []
        self.absent: set[str] = set()
        self.connected = False
        self.bus: Bus | None = None
        self._state: dict[str, ServoState] = {}
        self._due = {"position": -math.inf, "temperature": -math.inf, "watchdog": -math.inf}
        self._hw: dict[str, int] = {n: 0 for n in rig.servo_names}
        self._temp: dict[str, tuple[float, float]] = {}
        self.watchdog_units = bus_watchdog_units(rig.safety.bus_watchdog_ms)
        self.watchdog_recoveries: list[dict[str, Any]] = []
        self._t_connected = 0.0   # (clock) the recoveries' at_s count from it
        # servos a recovery found stopped by their Bus Watchdog, and where (rad), until the gate
        # takes them (watchdog_stops) to go on from there
        self._stopped: dict[str, float] = {}
        # of those, the ones the next goal write leaves where they stopped: its target was stepped
        # from where the servo was going (the gate had not taken the stop when it computed it)
        self._hold: set[str] = set()
        self._gap_max = 0.0   # the host's longest silence since the last read of address 98 (s)
        # a stop the periodic check found while reads had a deadline: (ids, gap, when found), and
        # whether a position read asked for after that has come (it says where each stopped)
        self._found: tuple[list[int], float, float] | None = None
        self._found_read = False
        self._asked_fast = -math.inf   # when the last position read was asked for
        self.torque_report: TorqueReport | None = None
        self._t_fed: float | None = None
        self._suspects: dict[int, list[str]] = {}  # id -> causes of its failed probes so far
        self._next_probe: dict[int, float] = {}    # absent id -> when to look for it again
        self._bus_down = 0
        self._bus_down_since = 0.0   # when the first read of a run with no reply ended
        self._bus_down_said = False
        self._probe_wait = 0
        self._pending: list[CommError] = []        # faults found while writing, raised by read_state
        self._open: tuple[str, object] | None = None   # a group read whose replies are still coming
        self.read_deadline: float | None = None    # group reads end by then (set_read_deadline)
        self.marks = [math.nan] * len(MARKS)
        self.mark_names = MARKS
        self.reads_postponed = 0

    def _load_calibration(self, calibration: Calibration | str | Path | None) -> Calibration | None:
        if isinstance(calibration, Calibration):
            return calibration
        if calibration is not None:
            return load_calibration(calibration, self.rig)
        if self.rig.path is not None and calibration_path(self.rig).is_file():
            return load_calibration(calibration_path(self.rig), self.rig)
        return None

    def _tick_range(self, name: str) -> tuple[int, int]:
        s, u = self.rig.servo(name), self.units[name]
        a, b = u.to_ticks(s.min), u.to_ticks(s.max)
        return min(a, b), max(a, b)

    @property
    def servo_names(self) -> tuple[str, ...]:
        return self.rig.servo_names

    def who(self, name: str) -> str:
        return f"servo {name} (id {self.ids[name]})"

    # -- connect and start-up checks --
    def connect(self) -> None:
        if self.connected:
            return
        if self._given_bus is not None:
            self.bus = self._given_bus
            self._budget_latency_ms = 0.0
        else:
            port = self._open_port()
            models = {self.ids[n]: self.specs[n] for n in self.servo_names}
            self.bus = DynamixelBus(port, models, names=self.names_by_id, retries=self.retries)
        try:
            self._check_servos()
            self._check_budget()
            with self._patient():
                self._prepare()
        except CommError as e:
            note = self._failed_start()
            raise _start_failed(e, note) from e
        except BaseException:
            self._failed_start()
            raise
        self.connected = True
        self._t_connected = self.clock()
        self._summarise_limit_advice()
        for line in self._advice_lines():
            log.warning("%s", line)

    def _advice_lines(self) -> list[str]:
        """The advice as logged: the same advice for several servos is one line naming them
        (a Return Delay Time set on the whole chain was 18 near-identical lines)."""
        groups: dict[tuple[str, str], list[str]] = {}
        lines: list[str] = []
        for a in self.advice:
            if a.servo is None or not a.message.startswith(prefix := f"{self.who(a.servo)}: "):
                lines.append(a.message)
                continue
            groups.setdefault((a.field, a.message[len(prefix):]), []).append(a.servo)
        for (_, rest), names in groups.items():
            who = self.who(names[0]) if len(names) == 1 else f"{len(names)} servos ({', '.join(names)})"
            lines.append(f"{who}: {rest}")
        return lines

    def _summarise_limit_advice(self) -> None:
        wide = [a.servo for a in self.advice if a.field == "position_limits"]
        if not wide:
            return
        self.advice = [a for a in self.advice if a.field != "position_limits"]
        self.advice.append(Advice(None, "position_limits",
                                  f"EEPROM position limits of {len(wide)} servo(s) ({', '.join(map(str, wide))}) are "
                                  f"wider than the rig's range: the servos are no backstop if software fails; "
                                  f"write the rig's limits with: nsa servo calibrate --write-eeprom"))

    def _open_port(self) -> PortHandler:
        port = self._port_handler
        if port is None:
            timer = usb_latency_timer_ms(self.port_name, self.sysfs_root)
            advice = latency_advice(self.port_name, timer, self.sysfs_root)
            if advice:
                self.advice.append(advice)
            # the budget counts the latency timer a USB adapter really has (a pty or a native
            # UART has none); reply timeouts keep the SDK's 16 ms margin where it is unknown
            self._budget_latency_ms = self._latency_ms if self._latency_ms is not None else timer or 0.0
            port = NsaPortHandler(self.port_name, self._latency_ms if self._latency_ms is not None else
                                  timer if timer is not None else DEFAULT_LATENCY_MS)
        else:
            self._budget_latency_ms = float(getattr(port, "latency_ms", 0.0))
        port.baudrate = self.baudrate
        open_port(port, self.port_name)
        return port

    def check_reachable(self) -> None:
        """Open the port, PING every servo of the rig (their model numbers checked) and close it
        again, raising what connect would: a wrong port, baud rate or servo id is found before a
        command's long work (a first replay trains models for minutes before it connects)."""
        if self.connected or self._given_bus is not None:
            return
        models = {self.ids[n]: self.specs[n] for n in self.servo_names}
        self.bus = DynamixelBus(self._open_port(), models, names=self.names_by_id, retries=self.retries)
        try:
            self._ping_servos()
        finally:
            self.bus.close()
            self.bus = None
            self.advice.clear()  # connect gathers (and logs) the advice again

    def _check_servos(self) -> None:
        self._ping_servos()
        with self._patient():
            for s in self.rig.servos:
                self._check_servo(s.name)

    def _failed_start(self) -> str:
        """A start that failed after the port opened: every servo's torque off (one broadcast:
        it reaches a servo that no longer answers too; a servo a killed run left with torque on,
        its watchdog cleared by the set-up, would hold torque with nobody in control), then the
        port closed. Returns what was done, for the error's one line."""
        bus, note = self.bus, "torque off sent to every servo"
        if bus is not None:
            try:
                bus.free_port()
                bus.broadcast_write(Reg.TORQUE_ENABLE, 0, next(iter(self.specs.values())))
            except RobotError as off:
                note = f"torque off could not be sent ({off})"
            try:
                bus.close()
            except Exception as closing:  # noqa: BLE001 - closing a vanished port
                log.debug("closing %s: %s", self.port_name, closing)
        self.bus, self.connected = None, False
        return note

    @contextlib.contextmanager
    def _patient(self) -> Iterator[None]:
        """Every reply waited for at least ``CONNECT_REPLY_WAIT_S`` (a port that allows it)."""
        port = getattr(self.bus, "port", None)
        if not hasattr(port, "min_timeout_ms"):
            yield
            return
        port.min_timeout_ms = CONNECT_REPLY_WAIT_S * 1000.0   # type: ignore[union-attr]
        try:
            yield
        finally:
            port.min_timeout_ms = 0.0   # type: ignore[union-attr]

    def _ping_servos(self) -> None:
        bus = self.bus
        assert bus is not None
        missing = []
        for s in self.rig.servos:
            try:
                number = bus.ping(s.id, retries=1)
            except CommError:
                missing.append(s)
                continue
            self._check_model(s, number)
        if missing and len(missing) < len(self.rig.servos):
            late, missing = missing, []
            with self._patient():
                for s in late:
                    try:
                        number = bus.ping(s.id, retries=0)
                    except CommError:
                        missing.append(s)
                        continue
                    log.info("%s answered PING only when waited for up to %g ms (a loaded host's tty layer, "
                             "or a slow adapter)", self.who(s.name), 1000.0 * CONNECT_REPLY_WAIT_S)
                    self._check_model(s, number)
        if missing:
            names = ", ".join(f"{s.name} (id {s.id})" for s in missing)
            hint = self._baud_hint() if len(missing) == len(self.rig.servos) else \
                "check their power and cables, and their ids (nsa servo scan)"
            raise CommError(f"{names} did not answer PING at {self.baudrate} baud on {self.port_name}; {hint}",
                            servo=missing[0].name, servo_id=missing[0].id)

    def _check_model(self, s: ServoConfig, number: int) -> None:
        spec = self.specs[s.name]
        if number != spec.model_number:
            raise RigConfigError(f"{self.rig.path or 'rig config'}: servo {s.name!r}.model: the rig says "
                                 f"{spec.name} (model number {spec.model_number}) but id {s.id} answers "
                                 f"model number {number} ({model_name(number)})")

    def _baud_hint(self) -> str:
        """No servo answers: look for them at the other baud rates (one broadcast PING each)."""
        assert self.bus is not None
        found = None
        for baud in HOST_BAUD_RATES:
            if baud == self.baudrate or not self.bus.set_baudrate(baud):
                continue
            log.info("no servo answers at %d baud; trying %d", self.baudrate, baud)
            if self.bus.broadcast_ping():
                found = baud
                break
        self.bus.set_baudrate(self.baudrate)
        if found:
            # only the rig file: nsa replay and nsa live take no --baud (the servo tools do)
            return f"servos answer at {found} baud: set [bus].baudrate = {found} in {self.rig.path or 'the rig file'}"
        return "none answered at any baud rate either: check the power supply, the cable and the adapter"

    def _check_servo(self, name: str) -> None:
        bus, spec, sid = self.bus, self.specs[name], self.ids[name]
        assert bus is not None
        want_rdt = int(round(self.rig.bus.return_delay_us / 2))
        want_mode = OPERATING_MODES.get(self.rig.bus.operating_mode)
        if want_mode is None:
            raise RigConfigError(f"{self.rig.path or 'rig config'}: bus.operating_mode: expected one of "
                                 f"{', '.join(OPERATING_MODES)}, got {self.rig.bus.operating_mode!r}")
        lo, hi = self.tick_limits[name]
        margin = int(round(LIMIT_MARGIN_RAD * spec.ticks_per_rad))
        eeprom_lo, eeprom_hi = max(0, lo - margin), min(spec.resolution - 1, hi + margin)
        rdt = bus.read(sid, Reg.RETURN_DELAY_TIME)
        mode = bus.read(sid, Reg.OPERATING_MODE)
        min_lim, max_lim = bus.read(sid, Reg.MIN_POSITION_LIMIT), bus.read(sid, Reg.MAX_POSITION_LIMIT)
        fixes: list[tuple[Reg, int]] = []
        if rdt != want_rdt:
            fixes.append((Reg.RETURN_DELAY_TIME, want_rdt))
            self.advice.append(Advice(name, "return_delay_time",
                                      f"{self.who(name)}: Return Delay Time is {rdt * 2} us, the rig expects "
                                      f"{want_rdt * 2} us ([bus].return_delay_us): each reply waits that long, "
                                      f"{rdt * 2 * len(self.rig.servos) / 1000:.1f} ms per group read; fix with "
                                      f"nsa servo calibrate --write-eeprom"))
        if mode != want_mode:
            if not self.write_eeprom:
                raise ServoFaultError(f"{self.who(name)}: Operating Mode is {mode}, the rig needs {want_mode} "
                                      f"({self.rig.bus.operating_mode}); goal positions would be ignored. "
                                      f"Set it with: nsa servo calibrate --write-eeprom", servo=name, servo_id=sid,
                                      register=Reg.OPERATING_MODE.value, kind="setup")
            fixes.append((Reg.OPERATING_MODE, want_mode))
        if min_lim > lo or max_lim < hi:
            if not self.write_eeprom:
                raise ServoFaultError(f"{self.who(name)}: position limits in EEPROM are {min_lim}..{max_lim} ticks "
                                      f"but the rig's range needs {lo}..{hi}: the servo would silently ignore "
                                      f"goals outside them. Write the rig's limits with: nsa servo calibrate "
                                      f"--write-eeprom", servo=name, servo_id=sid,
                                      register=Reg.MIN_POSITION_LIMIT.value, kind="setup")
            fixes += [(Reg.MIN_POSITION_LIMIT, eeprom_lo), (Reg.MAX_POSITION_LIMIT, eeprom_hi)]
        elif min_lim < eeprom_lo or max_lim > eeprom_hi:
            if self.write_eeprom:
                fixes += [(Reg.MIN_POSITION_LIMIT, eeprom_lo), (Reg.MAX_POSITION_LIMIT, eeprom_hi)]
            else:
                self.advice.append(Advice(name, "position_limits",
                                          f"{self.who(name)}: EEPROM position limits {min_lim}..{max_lim} ticks are "
                                          f"wider than the rig's {lo}..{hi}"))
        if self.rig.servo(name).max_speed > spec.no_load_speed:
            self.advice.append(Advice(name, "max_speed",
                                      f"{self.who(name)}: max_speed {self.rig.servo(name).max_speed:g} rad/s is above "
                                      f"the {spec.name}'s no-load speed {spec.no_load_speed:.1f} rad/s: it will lag"))
        if fixes and self.write_eeprom:
            if bus.read(sid, Reg.TORQUE_ENABLE):
                bus.write(sid, Reg.TORQUE_ENABLE, 0)  # EEPROM is locked while torque is on
            for reg, value in fixes:
                assert spec.addr(reg)[0] < EEPROM_END
                bus.write(sid, reg, value)
                log.info("%s: wrote %s = %d to EEPROM", self.who(name), reg.value, value)
            self.advice = [a for a in self.advice if not (a.servo == name and a.field in
                                                          ("return_delay_time", "position_limits"))]

    def _check_budget(self) -> None:
        if not self.check_budget:
            return
        bus_budget(self.rig, self.baudrate, latency_ms=self._budget_latency_ms).check()

    def _prepare(self) -> None:
        bus = self.bus
        assert bus is not None
        ids = [self.ids[n] for n in self.servo_names]
        for n in self.servo_names:
            self._prepare_servo(self.ids[n])
        self._writer = bus.sync_writer(Reg.GOAL_POSITION, ids)
        # every servo's Profile Velocity, for a recovery to write again (a fired watchdog may
        # leave it 0: no limit, the e-Manual's example of address 98)
        self._profile = bus.sync_writer(Reg.PROFILE_VELOCITY, ids)
        for n in self.servo_names:
            self._profile.set(self.ids[n], self._profile_velocity(n))
        self._fast = bus.sync_reader(Reg.PRESENT_CURRENT, Reg.PRESENT_POSITION, ids)
        self._slow = bus.sync_reader(Reg.PRESENT_INPUT_VOLTAGE, Reg.PRESENT_TEMPERATURE, ids)
        self._wd = bus.sync_reader(Reg.BUS_WATCHDOG, Reg.BUS_WATCHDOG, ids)
        now = self.clock()
        self._read_slow(now)
        self._read_fast(now)
        # the group write starts from where the servos are, so a partial first frame moves nothing
        self._writer.write({self.ids[n]: self.units[n].to_ticks(st.position) for n, st in self._state.items()})
        # armed last, all at once: armed one by one in the loop above, a servo a killed run left
        # with torque on fired again before anything reached it after its setup (17 servos x 4
        # transfers later; at 2 ms a transfer servos 1-7 did) and refused the first goal write
        bus.broadcast_write(Reg.BUS_WATCHDOG, self.watchdog_units, next(iter(self.specs.values())))
        self._t_fed = self.clock()
        self._due["watchdog"] = self._t_fed + 1.0 / self._rate("watchdog")  # (just armed: none fired)

    def _profile_velocity(self, name: str) -> int:
        """Profile Velocity register value: the rig's speed with headroom (a hardware backstop)."""
        s, spec = self.rig.servo(name), self.specs[name]
        return max(1, int(math.ceil(s.max_speed * PROFILE_HEADROOM / spec.velocity_unit)))

    def _prepare_servo(self, sid: int) -> None:
        """Profile Velocity (a hardware speed backstop) and the Bus Watchdog cleared: one that fired
        in an earlier run (it ended without a clean stop) refuses goals until then. :meth:`_prepare`
        arms them all after the first group write."""
        bus = self.bus
        assert bus is not None
        n = self.names_by_id[sid]
        bus.write(sid, Reg.PROFILE_VELOCITY, self._profile_velocity(n))
        if bus.read(sid, Reg.BUS_WATCHDOG) == BUS_WATCHDOG_FIRED:
            log.info("%s: its bus watchdog had fired (the last run did not end with a clean stop); cleared",
                     self.who(n))
        bus.write(sid, Reg.BUS_WATCHDOG, 0)

    # -- state reads --
    def set_read_deadline(self, t: float | None) -> None:
        """The state reads after each goal write return by ``t`` (this backend's clock): the next
        goal write is due then. A read that cannot fit waits for a later frame; one whose replies
        are still coming then stays open, and the next frames take them after their goal write
        (each reply still within its own timeout, so a silent servo is found as before)."""
        self.read_deadline = t

    def _poll(self) -> None:
        if self._open is not None and not self._collect(*self._open):
            return
        self._recover_found()
        for key, reader in (("position", self._fast), ("temperature", self._slow), ("watchdog", self._wd)):
            now = self.clock()
            if now < self._due[key]:
                continue
            budget = self._read_budget(key, reader, now)
            if budget is not None and budget <= 0.0:
                self.reads_postponed += 1
                self.marks[MARKS.index(key)] = READ_POSTPONED
                continue
            self._schedule(key, now)
            self.marks[MARKS.index(key) - 2] = self.clock()
            if key == "position":
                self._asked_fast = self.marks[MARKS.index(key) - 2]
            reader.request()
            if not self._collect(key, reader, budget):
                return
        self._recover_found()

    def _collect(self, key: str, reader: object, budget_ms: float | None | bool = False) -> bool:
        """Take the replies of ``reader``'s read that have come, within the budget (False: up to
        this frame's read deadline); True when the read is done (and its result taken), False
        while it stays open."""
        if budget_ms is False:
            budget_ms = None if self.read_deadline is None else max(0.0, 1000.0 * (self.read_deadline - self.clock()))
        i = MARKS.index(key)
        if math.isnan(self.marks[i - 2]):
            self.marks[i - 2] = self.clock()
        res = reader.collect(budget_ms)  # type: ignore[attr-defined]
        self.marks[i - 1] = self.clock()
        self.marks[i] = READ_CUT if res.cut else READ_MISSING if res.missing else READ_OK
        if res.cut:
            self._open = (key, reader)
            return False
        self._open = None
        {"position": self._take_fast, "temperature": self._take_slow, "watchdog": self._take_watchdog}[key](res)
        return True

    def _settle(self) -> None:
        """Finish an open read (its replies' own timeouts) before a transfer of another kind."""
        if self._open is not None:
            self._collect(*self._open, None)

    def _abandon(self) -> None:
        if self._open is not None:
            self._open[1].abandon()  # type: ignore[attr-defined]
            self._open = None

    def _read_budget(self, key: str, reader: object, now: float) -> float | None:
        """ms the read may take (None: no deadline); <= 0: no time for it in this frame."""
        if self.read_deadline is None:
            return None
        left = self.read_deadline - now
        need = read_transfer(key, 0.0, len(reader.ids), reader.length).wire_s(  # type: ignore[attr-defined]
            self.baudrate, self.rig.bus.return_delay_us, self._budget_latency_ms) + READ_MARGIN_S
        if left >= need or now - self._due[key] >= POSTPONE_MAX / self._rate(key):
            # (starved for too long: it starts now, and what does not fit comes next frame)
            return 1000.0 * max(left, 0.0)
        return 0.0

    def _rate(self, key: str) -> float:
        default = WATCHDOG_CHECK_HZ if key == "watchdog" else self.rig.frame_rate
        return float(self.rig.bus.state_rate_hz.get(key, 0.0)) or default

    def _schedule(self, key: str, now: float) -> None:
        # keep the phase, so the rate is the configured one and not stretched by each frame's
        # bus time; after a stall start afresh rather than read every frame to catch up
        period = 1.0 / self._rate(key)
        due = self._due[key] + period
        self._due[key] = due if now - due < period else now + period

    def _read_fast(self, now: float) -> None:
        self._schedule("position", now)
        self._asked_fast = self.clock()
        self._take_fast(self._fast.read())

    def _take_fast(self, res: SyncResult) -> None:
        self._alerts(res.errors)
        for sid, _ in res.raw.items():
            n = self.names_by_id[sid]
            u = self.units[n]
            pos = u.to_rad(signed(self._fast.field(res, sid, Reg.PRESENT_POSITION), 4))
            vel = u.velocity_to_rad_s(signed(self._fast.field(res, sid, Reg.PRESENT_VELOCITY), 4))
            cur = u.current_to_a(signed(self._fast.field(res, sid, Reg.PRESENT_CURRENT), 2))
            temp = self._temp.get(n, (math.nan, math.nan))[1]
            self._state[n] = ServoState(pos, vel, cur, temp, self._hw[n])
        self._missing(res, self._fast.ids, Reg.PRESENT_POSITION)
        if self._found is not None and self._asked_fast >= self._found[2]:
            self._found_read = True   # asked for after the stop was found: where each stopped

    def _read_slow(self, now: float) -> None:
        self._schedule("temperature", now)
        self._take_slow(self._slow.read())

    def _take_slow(self, res: SyncResult) -> None:
        self._alerts(res.errors)
        for sid in res.raw:
            n = self.names_by_id[sid]
            volts = self._slow.field(res, sid, Reg.PRESENT_INPUT_VOLTAGE) / 10.0
            temp = float(self._slow.field(res, sid, Reg.PRESENT_TEMPERATURE))
            self._temp[n] = (volts, temp)
            if n in self._state:
                old = self._state[n]
                self._state[n] = ServoState(old.position, old.velocity, old.current, temp, self._hw[n])
        self._missing(res, self._slow.ids, Reg.PRESENT_TEMPERATURE)

    def _alerts(self, errors: Mapping[int, int]) -> None:
        assert self.bus is not None
        for sid, err in errors.items():
            if err & ALERT_BIT:
                n = self.names_by_id[sid]
                self.bus.stats.alerts[sid] += 1
                self._hw[n] = self.bus.hardware_error(sid)
                if n in self._state:
                    old = self._state[n]
                    self._state[n] = ServoState(old.position, old.velocity, old.current, old.temperature, self._hw[n])

    def _missing(self, res: SyncResult, asked: list[int], reg: Reg) -> None:
        """Replies that did not come (or came garbled). None of the asked answered: the bus is
        down (after ``BUS_DOWN_READS`` such reads in a row, over at least ``BUS_DOWN_S``). Else each
        is isolated at once (out of the group reads) and probed later, off the hot path, by
        :meth:`_probe`."""
        missing = res.missing
        if not missing:
            self._bus_down, self._bus_down_said = 0, False
            return
        if len(missing) == len(asked) > 1:
            now = self.clock()
            if self._bus_down == 0:
                self._bus_down_since = now
            self._bus_down += 1
            silent_s = now - self._bus_down_since
            if self._bus_down >= BUS_DOWN_READS and silent_s >= BUS_DOWN_S and not self._bus_down_said:
                self._bus_down_said = True   # once per outage
                garbled = len(res.corrupt) == len(asked)
                why = ("every reply came garbled (bad CRC): noise or a bad ground on the bus, a wrong baud rate "
                       "or two devices answering" if garbled else
                       "no servo answers: the adapter, the servos' power supply or the cable at the first "
                       "servo; or the baud rate")
                self._pending.append(CommError(f"bus-wide failure on {self.port_name}: SYNC_READ of {reg.value} "
                                               f"got no usable reply from any of {len(asked)} servos "
                                               f"{self._bus_down} times running over {1000.0 * silent_s:.0f} ms: {why}",
                                               register=reg.value, cause="corrupt" if garbled else "bus"))
            return
        self._bus_down, self._bus_down_said = 0, False
        for sid in missing:
            self._isolate(sid)
            log.debug("%s: no usable reply to SYNC_READ of %s (%s); isolated, will probe it",
                      self.who(self.names_by_id[sid]), reg.value,
                      "garbled" if sid in res.corrupt else "timeout")
            self._suspects.setdefault(sid, [])

    def _isolate(self, sid: int) -> None:
        for reader in (self._fast, self._slow, self._wd):
            reader.remove(sid)
        self._state.pop(self.names_by_id[sid], None)

    def _rejoin(self, sid: int) -> None:
        for reader in (self._fast, self._slow, self._wd):
            reader.add(sid)

    def _probe(self, frame_start: float) -> None:
        """At most one single PING per frame, only if the frame has time left for its timeout:
        a suspect (recently silent) first, else a servo that has gone, every ``REPROBE_S``."""
        if (not self._suspects and not self._next_probe) or self._open is not None:
            return   # (a PING's reply must not be taken for one of an open read's)
        bus = self.bus
        assert bus is not None
        now = self.clock()
        left = 1.0 / self.rig.frame_rate - (now - frame_start) if self.read_deadline is None else \
            self.read_deadline - now
        self._probe_wait += 1
        # a suspect is probed within PROBE_WAIT_MAX frames even on a bus too slow for the frame
        # rate (a 16 ms USB latency timer); an absent servo only in a frame with time to spare
        if left < self._reply_timeout_s() and not (self._suspects and self._probe_wait >= PROBE_WAIT_MAX):
            return
        self._probe_wait = 0
        if self._suspects:
            sid = next(iter(self._suspects))
        else:
            due = [i for i, t in self._next_probe.items() if now >= t]
            if not due:
                return
            sid = due[0]
        n = self.names_by_id[sid]
        self.marks[MARKS.index("probe0")] = now
        try:
            number = bus.ping(sid, retries=0)
        except CommError as e:
            self.marks[MARKS.index("probe1")] = self.clock()
            if sid in self._next_probe:
                self._next_probe[sid] = now + REPROBE_S
                return
            causes = self._suspects[sid]
            causes.append(e.cause or "timeout")
            if len(causes) >= SUSPECT_PROBES:
                self._declare_gone(sid, causes)
            return
        self.marks[MARKS.index("probe1")] = self.clock()
        if number != self.specs[n].model_number:
            log.error("%s answers as model %d (%s), not %s: left out", self.who(n), number, model_name(number),
                      self.specs[n].name)
            return
        if sid in self._suspects:
            del self._suspects[sid]
            log.debug("%s: one status packet lost (it answers PING)", self.who(n))
            self._rejoin(sid)
            return
        self._come_back(sid)

    def _reply_timeout_s(self) -> float:
        """What a reply that does not come costs: the SDK's wait (2 latency timers + 2 ms + the
        packet's wire time) and the drain after it (robot.dynamixel.bus)."""
        latency = float(getattr(getattr(self.bus, "port", None), "latency_ms", 0.0))
        return (2.0 * latency + 2.5 + max(2.0, 2.0 * latency)) / 1000.0

    def _declare_gone(self, sid: int, causes: list[str]) -> None:
        n = self.names_by_id[sid]
        del self._suspects[sid]
        self.absent.add(n)
        self._next_probe[sid] = self.clock() + REPROBE_S
        if all(c == "corrupt" for c in causes):
            why = (f"its replies come garbled (bad CRC, {len(causes) + 1} in a row): noise on its data line, a "
                   f"loose connector or a device at another baud")
            cause = "corrupt"
        else:
            why = "no status packet to SYNC_READ nor to PING: it has gone from the bus (power, cable or id)"
            cause = "timeout"
        self._pending.append(CommError(f"{self.who(n)}: {why}. It is left out of the reads and looked for "
                                       f"again every {REPROBE_S:g} s", servo=n, servo_id=sid,
                                       register=Reg.PRESENT_POSITION.value, cause=cause))

    def _come_back(self, sid: int) -> None:
        """A servo that had gone answers again: set it up as at connect, torque off (it may have
        been power-cycled), back into the reads; the gate decides whether it rejoins the show."""
        n = self.names_by_id[sid]
        try:
            self.bus.write(sid, Reg.TORQUE_ENABLE, 0, raise_alert=False)  # type: ignore[union-attr]
            self._prepare_servo(sid)
            # armed at once: torque is off, so it has no deadline to miss before the next frame
            self.bus.write(sid, Reg.BUS_WATCHDOG, self.watchdog_units)  # type: ignore[union-attr]
        except RobotError as e:
            log.warning("%s answers again but could not be set up: %s", self.who(n), e)
            self._next_probe[sid] = self.clock() + REPROBE_S
            return
        del self._next_probe[sid]
        self.absent.discard(n)
        self._rejoin(sid)
        log.warning("%s answers again: set up (torque off) and read again", self.who(n))

    # -- the Bus Watchdog --
    def _fed(self) -> float:
        """A packet to every servo has just gone out: note the host's silence before it."""
        now = self.clock()
        if self._t_fed is not None:
            self._gap_max = max(self._gap_max, now - self._t_fed)
        self._t_fed = now
        return now

    def _check_watchdog(self) -> set[str]:
        """The host has been silent for most of the watchdog time (it stalled): find the servos
        whose watchdog fired (they stopped) and recover them (:meth:`_recover`). Returns the
        servos recovered."""
        if self._t_fed is None:
            return set()
        silent = self.clock() - self._t_fed
        if silent < 0.8 * self.watchdog_units * BUS_WATCHDOG_UNIT_MS / 1000.0:
            return set()
        self._settle()
        res = self._wd.read()
        self._schedule("watchdog", self.clock())
        fired = [sid for sid, v in res.data.items() if v == BUS_WATCHDOG_FIRED]
        self._gap_max = 0.0
        self._found = None   # (this read saw every servo still stopped)
        return self._recover(fired, silent) if fired else set()

    def _take_watchdog(self, res: SyncResult) -> None:
        """The periodic read of address 98: servos that stopped while this host kept sending (its
        packets reached them late, or not at all) are recovered as after a stall of the host."""
        self._alerts(res.errors)
        self._missing(res, self._wd.ids, Reg.BUS_WATCHDOG)
        fired = [sid for sid, v in res.data.items() if v == BUS_WATCHDOG_FIRED]
        gap, self._gap_max = self._gap_max, 0.0
        if not fired:
            return
        if self.read_deadline is None:
            self._recover(fired, None, gap)   # (nsa replay: no deadline, so at once, with its own read)
            return
        # Reads have a deadline (nsa live): the recovery's position read and four writes (7.8 ms
        # of wire for 18 servos at 1 Mbps) made the next goal write 2.3 ms late at 100 Hz. The
        # frames' own next position read says where each stopped, and the writes go in the first
        # frame with time for them (:meth:`_recover_found`).
        old = [] if self._found is None else self._found[0]
        self._found = (sorted(set(old) | set(fired)), max(gap, 0.0 if self._found is None else self._found[1]),
                       self.clock())
        self._found_read = False

    def _recover_found(self) -> None:
        """The stop the check found, recovered once a position read asked for after it has come
        and this frame has time for the writes before its read deadline; after ``POSTPONE_MAX``
        position periods without (the read postponed, or cut), at once with a read of its own."""
        if self._found is None or self._open is not None:
            return
        fired, gap, t_found = self._found
        now = self.clock()
        late = now - t_found >= POSTPONE_MAX / self._rate("position")
        if not (self._found_read or late):
            return
        if not late and self.read_deadline is not None:
            need = sum(t.wire_s(self.baudrate, self.rig.bus.return_delay_us, self._budget_latency_ms)
                       for t in recovery_transfers(len(fired))) + READ_MARGIN_S
            if self.read_deadline - now < need:
                return
        self._found = None
        # (after this frame's goal write: the gate takes the stops, watchdog_stops(), before it
        # computes the next one, so the hold _recover sets is let go before any write; it matters
        # on the host-silent path, which recovers between the gate's command and its write)
        self._recover(fired, None, gap, read=late)

    def _recover(self, fired: list[int], silent: float | None, gap: float = 0.0, read: bool = True) -> set[str]:
        """Clear the watchdog of the servos that ``fired`` whose position is read, set their goal
        to where they stopped and re-arm it; goals would be refused until then; and write every
        Profile Velocity again. A few transfers for the whole bus (one position read, three group
        writes, one broadcast), so that the first servo cleared is not starved again while the
        last is seen to. ``silent``: the host's own silence that found them (s), None when the
        periodic read did (``gap``: the host's longest silence before it); ``read`` False: the
        positions already read since the stop was found are where they stopped. Returns the
        servos recovered."""
        bus = self.bus
        assert bus is not None
        spec = next(iter(self.specs.values()))
        if read:
            self._read_fast(self.clock())   # (a fired servo answers reads)
        ticks = {}
        for sid in fired:
            n = self.names_by_id[sid]
            if n in self._state:
                lo, hi = self.tick_limits[n]
                ticks[sid] = min(max(self.units[n].to_ticks(self._state[n].position), lo), hi)
                self._stopped[n] = self.units[n].to_rad(ticks[sid])
                self._hold.add(n)
        if not ticks:
            return set()
        # Cleared: only these, each with its goal set where it stopped. A servo whose position did
        # not come, or that fired after the read, stays fired (stopped, its goals refused) for the
        # next look: cleared by a broadcast, it took the next goal write, stepped from where the
        # gate was going while it stood (the jump of session 27, on a rarer path).
        bus.sync_writer(Reg.BUS_WATCHDOG, list(ticks)).write({})
        self._writer.write(ticks)
        self._profile.write({})   # the speed backstop again: the stop may have zeroed it
        bus.broadcast_write(Reg.BUS_WATCHDOG, self.watchdog_units, spec)
        self._fed()
        names = [self.names_by_id[i] for i in ticks]
        wd_ms = self.rig.safety.bus_watchdog_ms
        now = self.clock()
        # (the JSON's record: when since connect, and how many goal writes had gone out before)
        when = {"time": now, "at_s": now - self._t_connected, "goal_writes": self._writer.sent - 1}
        if silent is not None:
            self.watchdog_recoveries.append({**when, "silent_ms": silent * 1000.0, "servos": names,
                                             "found": "host_silent"})
            log.warning("bus watchdog: %d servo(s) (%s) stopped after %.0f ms without a packet from this host "
                        "(safety.bus_watchdog_ms %g): cleared, goal set to where each stopped, re-armed; "
                        "playback goes on from there", len(names), ", ".join(names), silent * 1000.0, wd_ms)
        else:
            self.watchdog_recoveries.append({**when, "silent_ms": gap * 1000.0, "servos": names,
                                             "found": "check"})
            # (a host silence of most of the watchdog time since the last read: the servos may have
            # fired after the host's own look at it; the message must not say the host kept sending)
            why = ("this host was silent for up to %.0f ms" if gap >= 0.8 * wd_ms / 1000.0 else
                   "though this host sent to them at least every %.0f ms") % (gap * 1000.0)
            log.warning("bus watchdog: %d servo(s) (%s) had stopped, %s (safety.bus_watchdog_ms %g): its "
                        "packets reached them late or not at all (a USB adapter's latency timer, a hub, a loaded "
                        "pty, a stalled host); found by the read of address 98 every %.0f ms: cleared, goal set "
                        "to where each stopped, re-armed; playback goes on from there", len(names),
                        ", ".join(names), why, wd_ms, 1000.0 / self._rate("watchdog"))
        return set(names)

    def watchdog_stops(self) -> dict[str, float]:
        """The servos a recovery found stopped by their Bus Watchdog since the last call, with
        where each stopped (rad, its goal now). The gate goes on from there: its last command is
        where the servo was going, and the servo may have stood still while it advanced (the host
        kept sending, the servos did not hear it, and their goals refused the writes), so the next
        command stepped from it jumped the goal by all that way (17 speed caps in one write,
        tests/robot/test_watchdog.py)."""
        out, self._stopped = self._stopped, {}
        self._hold -= set(out)   # the gate's next command steps from where each stopped
        return out

    # -- Backend --
    def _require(self) -> Bus:
        if not self.connected or self.bus is None:
            raise CommError(f"DynamixelBackend on {self.port_name}: not connected (call connect() first)")
        return self.bus

    def _names(self, names: Iterable[str] | None) -> list[str]:
        out = list(self.servo_names if names is None else names)
        for n in out:
            if n not in self.ids:
                raise UnknownServoError(f"no servo named {n!r} in {self.rig.path or 'the rig'}; servos are "
                                        f"{', '.join(self.servo_names)}")
        return out

    def enable_torque(self, names: Iterable[str] | None = None) -> None:
        """Torque on, each servo first told to stay where it is (no jump to a stale goal).

        Servos that kept torque (the gate's ``hold`` fault, then ``clear_fault``) have their Bus
        Watchdog running: one that fired while nothing was written is cleared first (its goal
        would be refused), and the others are fed while the servos are set up one by one (three
        transfers each: the last of 18 would wait longer than the watchdog)."""
        bus = self._require()
        self._settle()
        self._check_watchdog()
        whole = names is None
        # every servo at once is a start (or a hold's clear_fault): each reply waited for as at
        # connect; one servo rejoining mid-show keeps the frame's own timeouts
        with self._patient() if whole else contextlib.nullcontext():
            try:
                for n in self._names(names):
                    self._enable_one(bus, n)
            except CommError as e:
                if not whole:
                    raise
                # the servos before it have torque on, it may have too (its reply lost, not its
                # write): nothing may be left holding torque with the start refused
                try:
                    self.disable_torque()
                    done = f"torque off on every servo ({len(self.servo_names)} confirmed)"
                except CommError as off:
                    done = str(off)
                raise _start_failed(e, done) from e

    def _enable_one(self, bus: Bus, n: str) -> None:
        if n in self.absent:
            raise CommError(f"{self.who(n)}: has gone from the bus; cannot enable its torque", servo=n,
                            servo_id=self.ids[n])
        if self._t_fed is not None and \
                self.clock() - self._t_fed >= self.watchdog_units * BUS_WATCHDOG_UNIT_MS / 4000.0:
            self._writer.write({})   # the last goals again: feeds every Bus Watchdog, moves nothing
            self._fed()
        sid = self.ids[n]
        present = signed(bus.read(sid, Reg.PRESENT_POSITION), 4)
        # the group write's stored goal too: a feed of it (below, keep_alive) re-sent a servo
        # moved by hand past the rig's range out of it again
        goal = min(max(present, self.tick_limits[n][0]), self.tick_limits[n][1])
        bus.write(sid, Reg.GOAL_POSITION, goal)
        self._writer.set(sid, goal)
        bus.write(sid, Reg.TORQUE_ENABLE, 1)

    def disable_torque(self, names: Iterable[str] | None = None) -> None:
        """Torque off. For all servos: one broadcast write (it reaches even a servo that no
        longer answers reads), then each servo is asked to confirm (a status packet with the
        hardware-alert bit confirms too: an overheated servo that switched off has switched off).
        ``torque_report`` says which confirmed; a CommError names those that could not (they may
        still hold torque; their bus watchdog stops them within ``safety.bus_watchdog_ms``)."""
        bus = self._require()
        # Torque off is the last word: whatever transfer an interrupt cut short, the port is
        # freed first (reads and group reads outside the guarded calls can leave it "in use"),
        # and a read still open is given up.
        self._abandon()
        bus.free_port()
        if names is not None:
            for n in self._names(names):
                bus.write(self.ids[n], Reg.TORQUE_ENABLE, 0, raise_alert=False)
            return
        unconfirmed: list[str] = []
        first: RobotError | None = None
        try:
            bus.broadcast_write(Reg.TORQUE_ENABLE, 0, next(iter(self.specs.values())))
        except CommError as e:
            first = e
        for n in self.servo_names:
            if isinstance(first, CommError) and first.cause == "port":
                unconfirmed.append(n)  # the port is gone: nothing can be confirmed
                continue
            try:
                if bus.read(self.ids[n], Reg.TORQUE_ENABLE, raise_alert=False, retries=1):
                    bus.write(self.ids[n], Reg.TORQUE_ENABLE, 0, raise_alert=False)
            except RobotError as e:
                unconfirmed.append(n)
                first = first or e
                if isinstance(e, CommError) and e.cause == "port":
                    first = e
        self.torque_report = TorqueReport(
            total=len(self.servo_names), confirmed=tuple(n for n in self.servo_names if n not in unconfirmed),
            unconfirmed=tuple(unconfirmed), watchdog_ms=self.watchdog_units * BUS_WATCHDOG_UNIT_MS)
        if unconfirmed:
            who = ", ".join(self.who(n) for n in unconfirmed)
            why = "the serial port failed" if isinstance(first, CommError) and first.cause == "port" else \
                "they did not confirm it"
            raise CommError(f"torque off sent, but {why} for {who}: they may still hold torque; their bus "
                            f"watchdog stops them where they are within {self.torque_report.watchdog_ms} ms; "
                            f"power them off to release them", servo=unconfirmed[0], servo_id=self.ids[unconfirmed[0]],
                            register=Reg.TORQUE_ENABLE.value,
                            cause=first.cause if isinstance(first, CommError) else None)

    def write_targets(self, targets: Mapping[str, float]) -> None:
        self._require()
        frame_start = self.clock()
        self.marks[:] = _NO_MARKS
        port = getattr(self.bus, "port", None)
        if hasattr(port, "io_max_s"):
            port.io_max_s = port.wait_s = 0.0  # type: ignore[union-attr]
        self._check_watchdog()
        # servos a recovery found stopped, their stop not yet taken by the gate: they hold there
        # this once (the target was stepped from where they were going)
        held, self._hold = self._hold, set()
        ticks = {}
        for n in self._names(targets):
            if n in held:
                continue
            lo, hi = self.tick_limits[n]
            # the last line of defence: never a tick outside the rig's range
            ticks[self.ids[n]] = min(max(self.units[n].to_ticks(float(targets[n])), lo), hi)
        self.marks[0] = self.clock()
        self._writer.write(ticks)
        self.marks[1] = self._fed()
        self.marks[-2] = self._writer.sent
        self._poll()
        self._probe(frame_start)
        # the frame's reads feed the Bus Watchdog too: no keep-alive right after a long frame
        self._fed()
        self.marks[-3] = getattr(port, "io_max_s", math.nan)
        self.marks[-1] = getattr(port, "wait_s", math.nan)

    def keep_alive(self) -> None:
        """Between frames (the gate's ``tick``): when no goal has gone out for most of a frame
        (``KEEP_ALIVE_FRAMES``), send the last goals again, which feeds every servo's Bus
        Watchdog without moving anything, and keeps the bus's cadence while no new targets come."""
        self._require()
        if self._t_fed is not None and self.clock() - self._t_fed >= KEEP_ALIVE_FRAMES / self.rig.frame_rate:
            self._check_watchdog()
            self.marks[:] = _NO_MARKS
            self.marks[0] = self.clock()
            self._writer.write({})
            self.marks[1] = self._fed()
            self.marks[-2] = self._writer.sent

    def read_state(self, names: Iterable[str] | None = None) -> dict[str, ServoState]:
        """The latest state of each servo that answers; a fault found while writing (a servo gone,
        the bus down) is raised here, once."""
        self._require()
        if self._pending:
            raise self._pending.pop(0)
        return {n: self._state[n] for n in self._names(names) if n in self._state}

    def close(self) -> None:
        self._abandon()
        if self.bus is not None:
            if self.connected:
                try:  # a clean stop leaves no watchdog armed for the next program on this bus
                    self.bus.broadcast_write(Reg.BUS_WATCHDOG, 0, next(iter(self.specs.values())))
                except RobotError as e:
                    log.debug("clearing the bus watchdog on %s: %s", self.port_name, e)
            try:
                self.bus.close()
            except Exception as e:  # noqa: BLE001 - closing a vanished port
                log.debug("closing %s: %s", self.port_name, e)
        self.connected = False
        self.bus = None
