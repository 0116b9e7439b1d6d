"""A simulated Dynamixel X-series servo: its control table as bytes, the access rules the real
one enforces, the Bus Watchdog, and a small model of motion, current and temperature.

The Bus Watchdog follows the X-series e-Manual (address 98): with 1..127 written (units of
20 ms) and torque on, a servo that receives no instruction packet for that long stops (it holds
where it is), its Bus Watchdog reads 0xFF and its goal registers refuse writes (a Data Range
error) until the host writes 0 to the Bus Watchdog; a new value re-arms it. Torque stays as it
was. "When it stops, the Profile Acceleration(108) and Profile Velocity(112) are applied as 0"
(the e-Manual's example) is read as the registers becoming 0 (no profile limit): the worst case
for a host that set Profile Velocity as a backstop.
"""

from __future__ import annotations

import math

from robot.backend import HARDWARE_ERROR_FLAGS
from robot.dynamixel.tables import (BUS_WATCHDOG_FIRED, BUS_WATCHDOG_MAX, BUS_WATCHDOG_UNIT_MS, EEPROM_END,
                                    GOAL_REGS, READ_ONLY, ModelSpec, Reg)
from robot.simulated.protocol import (ERR_ACCESS, ERR_ALERT, ERR_DATA_LENGTH, ERR_DATA_LIMIT, ERR_DATA_RANGE,
                                      ERR_RESULT_FAIL)

TABLE_SIZE = 147
FIRMWARE = 52
POSITION_MODES = (3, 4, 5)
SHUTDOWN_DEFAULT = 0x34  # overheating, electrical shock, overload (the factory setting)


class SimServo:
    """One servo. ``step(dt)`` moves it toward its goal at the profile speed (capped by the
    model's no-load speed), and updates current (rising with speed, acceleration and an external
    ``load`` in 0..1 of stall) and temperature (rising with current squared)."""

    STALL_CURRENT_A = 1.5
    HEAT_PER_A2 = 1.2          # degC/s per A^2
    COOL_TAU_S = 120.0
    ACCEL_RAD_S2 = 400.0       # the motor's own limit when Profile Acceleration is 0

    def __init__(self, dxl_id: int, spec: ModelSpec, *, position_tick: int = 2048, return_delay_us: int = 0,
                 baud_reg: int = 3, operating_mode: int = 3, temperature_c: float = 30.0,
                 ambient_c: float = 25.0):
        self.spec = spec
        self.mem = bytearray(TABLE_SIZE)
        self.ambient_c = ambient_c
        self.load = 0.0
        self.pos = float(position_tick)
        self.vel = 0.0   # ticks/s
        self.current_a = 0.0
        self.temperature_c = temperature_c
        self.t = 0.0                 # the servo's own clock (s), advanced with its physics
        self.fed_at = 0.0            # when it last received an instruction packet
        self.watchdog_fired_at: float | None = None
        self.set(Reg.MODEL_NUMBER, spec.model_number)
        self.set(Reg.FIRMWARE_VERSION, FIRMWARE)
        self.set(Reg.ID, dxl_id)
        self.set(Reg.BAUD_RATE, baud_reg)
        self.set(Reg.RETURN_DELAY_TIME, return_delay_us // 2)
        self.set(Reg.OPERATING_MODE, operating_mode)
        self.set(Reg.TEMPERATURE_LIMIT, spec.default_temperature_limit)
        self.set(Reg.MAX_VOLTAGE_LIMIT, int(spec.nominal_voltage * 14))
        self.set(Reg.MIN_VOLTAGE_LIMIT, int(spec.nominal_voltage * 6))
        self.set(Reg.VELOCITY_LIMIT, int(spec.no_load_speed / spec.velocity_unit))
        self.set(Reg.MAX_POSITION_LIMIT, spec.resolution - 1)
        self.set(Reg.MIN_POSITION_LIMIT, 0)
        self.set(Reg.SHUTDOWN, SHUTDOWN_DEFAULT)
        self.set(Reg.STATUS_RETURN_LEVEL, 2)
        self.set(Reg.GOAL_POSITION, position_tick)
        self.set(Reg.PRESENT_INPUT_VOLTAGE, int(spec.nominal_voltage * 10))
        self._sync_present()

    # -- the control table --
    @property
    def id(self) -> int:
        return self.mem[7]

    def get(self, reg: Reg) -> int:
        addr, size = self.spec.addr(reg)
        return int.from_bytes(self.mem[addr:addr + size], "little")

    def set(self, reg: Reg, value: int) -> None:
        addr, size = self.spec.addr(reg)
        self.mem[addr:addr + size] = (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")

    @property
    def torque(self) -> bool:
        return bool(self.mem[64])

    @property
    def return_delay_s(self) -> float:
        return self.get(Reg.RETURN_DELAY_TIME) * 2e-6

    @property
    def status_return_level(self) -> int:
        return self.get(Reg.STATUS_RETURN_LEVEL)

    @property
    def hardware_error(self) -> int:
        return self.get(Reg.HARDWARE_ERROR_STATUS)

    @property
    def watchdog_fired(self) -> bool:
        return self.get(Reg.BUS_WATCHDOG) == BUS_WATCHDOG_FIRED

    def feed(self) -> None:
        """An instruction packet reached this servo (any packet feeds the Bus Watchdog)."""
        self.fed_at = self.t

    def _watchdog_deadline(self) -> float | None:
        n = self.get(Reg.BUS_WATCHDOG)
        if not self.torque or not 1 <= n <= BUS_WATCHDOG_MAX:
            return None
        return self.fed_at + n * BUS_WATCHDOG_UNIT_MS / 1000.0

    def _fire_watchdog(self) -> None:
        self.set(Reg.BUS_WATCHDOG, BUS_WATCHDOG_FIRED)
        self.set(Reg.GOAL_POSITION, int(round(self.pos)))  # it stops where it is
        self.set(Reg.PROFILE_VELOCITY, 0)
        self.set(Reg.PROFILE_ACCELERATION, 0)
        self.watchdog_fired_at = self.t

    def error_byte(self, err: int = 0) -> int:
        return err | (ERR_ALERT if self.hardware_error else 0)

    def read(self, addr: int, length: int) -> tuple[int, bytes]:
        if length <= 0 or addr + length > TABLE_SIZE:
            return ERR_ACCESS, b""
        return 0, bytes(self.mem[addr:addr + length])

    def _regs_in(self, addr: int, length: int) -> list[Reg]:
        out = []
        for reg, (a, s) in self.spec.table.items():
            if a < addr + length and addr < a + s:
                out.append(reg)
        return out

    def write(self, addr: int, data: bytes) -> int:
        """Apply a WRITE; returns the status error number (0: done)."""
        if not data or addr + len(data) > TABLE_SIZE:
            return ERR_DATA_LENGTH
        regs = self._regs_in(addr, len(data))
        if any(r in READ_ONLY for r in regs):
            return ERR_ACCESS
        if addr < EEPROM_END and self.torque:
            return ERR_ACCESS  # EEPROM is locked while torque is on
        if self.watchdog_fired and any(r in GOAL_REGS for r in regs):
            # goals are read-only until the host clears the Bus Watchdog, and the e-Manual's
            # answer to a goal written meanwhile is a Data Range error (control table, address 98)
            return ERR_DATA_RANGE
        new = bytearray(self.mem)
        new[addr:addr + len(data)] = data
        if Reg.GOAL_POSITION in regs:
            a, s = self.spec.addr(Reg.GOAL_POSITION)
            goal = int.from_bytes(new[a:a + s], "little", signed=True)
            if self.get(Reg.OPERATING_MODE) == 3 and not self.get(Reg.MIN_POSITION_LIMIT) <= goal <= \
                    self.get(Reg.MAX_POSITION_LIMIT):
                return ERR_DATA_LIMIT
        if Reg.BUS_WATCHDOG in regs:
            a, _ = self.spec.addr(Reg.BUS_WATCHDOG)
            if new[a] > BUS_WATCHDOG_MAX:
                return ERR_DATA_RANGE
            if self.watchdog_fired and new[a]:
                return ERR_ACCESS  # only 0 clears a fired watchdog
        if Reg.TORQUE_ENABLE in regs and new[64] and self.hardware_error:
            return ERR_RESULT_FAIL  # torque stays off until a reboot clears the error
        self.mem[:] = new
        if Reg.TORQUE_ENABLE in regs and not self.torque:
            self.vel = 0.0
        return 0

    # -- faults and reboot --
    def raise_hardware_error(self, kind: str) -> None:
        bit = HARDWARE_ERROR_FLAGS[kind]
        self.set(Reg.HARDWARE_ERROR_STATUS, self.hardware_error | bit)
        if self.get(Reg.SHUTDOWN) & bit:
            self.mem[64] = 0  # the servo shuts its torque off by itself

    def reboot(self) -> None:
        self.set(Reg.HARDWARE_ERROR_STATUS, 0)
        self.mem[64] = 0
        self.set(Reg.BUS_WATCHDOG, 0)  # RAM comes back at its defaults
        self.vel = 0.0
        self.set(Reg.GOAL_POSITION, int(round(self.pos)))

    # -- physics --
    def advance(self, dt: float, max_step: float = 0.001) -> None:
        """Let ``dt`` seconds pass: motion in steps of at most ``max_step`` while it moves, the
        control table updated once at the end; the Bus Watchdog fires at its deadline."""
        while dt > 1e-12:
            moving = self.vel != 0.0 or (self.torque and int.from_bytes(self.mem[116:120], "little", signed=True)
                                          != self.pos)
            h = min(dt, max_step) if moving else dt
            deadline = self._watchdog_deadline()
            if deadline is not None and deadline <= self.t + h:
                h = max(deadline - self.t, 0.0)
                if h > 0:
                    self._step(h)
                self.t += h
                dt -= h
                self._fire_watchdog()
                continue
            self._step(h)
            self.t += h
            dt -= h
        self._sync_present()

    def _step(self, dt: float) -> None:
        spec = self.spec
        tpr = spec.ticks_per_rad
        prev_vel = self.vel
        if self.torque and self.mem[11] in POSITION_MODES:
            goal = int.from_bytes(self.mem[116:120], "little", signed=True)
            profile = int.from_bytes(self.mem[112:116], "little") * spec.velocity_unit
            vmax = (min(profile, spec.no_load_speed) if profile > 0 else spec.no_load_speed) * (1.0 - self.load)
            vmax_t = max(vmax, 0.0) * tpr
            acc = int.from_bytes(self.mem[108:112], "little") * spec.accel_unit or self.ACCEL_RAD_S2
            d = goal - self.pos
            v_des = math.copysign(min(abs(d) / dt, math.sqrt(2 * acc * tpr * abs(d)), vmax_t), d)
            self.vel += max(-acc * tpr * dt, min(acc * tpr * dt, v_des - self.vel))
            step = self.vel * dt
            if d and step / d >= 1.0:  # arrives within this step
                self.pos, self.vel = float(goal), 0.0
            else:
                self.pos += step
            accel = abs(self.vel - prev_vel) / dt / tpr
            self.current_a = min(self.STALL_CURRENT_A, 0.05 + self.load * self.STALL_CURRENT_A
                                 + 0.02 * abs(self.vel) / tpr + 0.002 * accel)
        else:
            self.vel = 0.0
            self.current_a = 0.0
        # first-order thermal model, exact over the step for constant current
        t_eq = self.ambient_c + self.HEAT_PER_A2 * self.current_a ** 2 * self.COOL_TAU_S
        self.temperature_c = t_eq + (self.temperature_c - t_eq) * math.exp(-dt / self.COOL_TAU_S)
        if self.temperature_c >= self.mem[31] and not self.hardware_error & HARDWARE_ERROR_FLAGS["overheating"]:
            self.raise_hardware_error("overheating")

    def _sync_present(self) -> None:
        spec = self.spec
        self.set(Reg.PRESENT_POSITION, int(round(self.pos)))
        self.set(Reg.PRESENT_VELOCITY, int(round(self.vel / spec.ticks_per_rad / spec.velocity_unit)))
        unit = spec.current_unit_a
        self.set(Reg.PRESENT_CURRENT, int(round(self.current_a / unit)) if unit else
                 int(round(1000 * self.current_a / self.STALL_CURRENT_A)))
        self.set(Reg.PRESENT_TEMPERATURE, int(round(self.temperature_c)))
        self.set(Reg.MOVING, int(abs(self.vel) > 1.0))
