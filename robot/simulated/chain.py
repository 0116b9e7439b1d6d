"""A chain of simulated servos on one Protocol 2.0 bus: it parses instruction packets, answers
with status packets, moves the servos as its clock advances, accounts wire time at the baud, and
injects faults (dropped replies, corrupt CRC, hardware-error bits, a servo vanishing)."""

from __future__ import annotations

import threading
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

from robot.config import RigConfig
from robot.dynamixel.tables import BAUD_RATES, Reg, model_spec
from robot.dynamixel.units import ServoUnits
from robot.simulated.protocol import (BROADCAST_ID, ERR_CRC, ERR_DATA_LENGTH, ERR_INSTRUCTION, PING, READ, REBOOT,
                                    SYNC_READ, SYNC_WRITE, WRITE, Packet, PacketParser, build_status)
from robot.simulated.servo import SimServo

BAUD_REG = {v: k for k, v in BAUD_RATES.items()}
PHYSICS_STEP_S = 0.001


@dataclass
class ChainStats:
    bytes_in: int = 0
    bytes_out: int = 0
    wire_time_s: float = 0.0
    packets: Counter = field(default_factory=Counter)
    crc_errors: int = 0
    dropped: int = 0
    corrupted: int = 0
    reads: Counter = field(default_factory=Counter)   # (register address, length) -> READ packets
    baud_mismatch_bytes: int = 0
    # goal writes that reached each servo: when the last came, and the longest gap between two
    last_goal: dict[int, float] = field(default_factory=dict)
    max_goal_gap: dict[int, float] = field(default_factory=dict)

    def goal_written(self, dxl_id: int, t: float) -> None:
        last = self.last_goal.get(dxl_id)
        if last is not None:
            self.max_goal_gap[dxl_id] = max(self.max_goal_gap.get(dxl_id, 0.0), t - last)
        self.last_goal[dxl_id] = t

    def reset_goal_gaps(self) -> None:
        self.last_goal.clear()
        self.max_goal_gap.clear()


@dataclass
class _Faults:
    drop: Counter = field(default_factory=Counter)      # id -> replies to drop
    corrupt: Counter = field(default_factory=Counter)   # id -> replies to send with a bad CRC
    vanished: set[int] = field(default_factory=set)
    vanish_at: dict[int, float] = field(default_factory=dict)
    late: Counter = field(default_factory=Counter)      # id -> replies to send late
    late_s: dict[int, float] = field(default_factory=dict)
    # (id, register address) -> the value (first data byte) whose WRITE gets no status packet, or
    # None for any value; and id -> status packets so withheld (``lose_write_status``)
    silent_writes: dict[tuple[int, int], int | None] = field(default_factory=dict)
    lost_status: Counter = field(default_factory=Counter)


class SimChain:
    """Servos by id on a bus at ``baudrate``. Its clock ``now`` (s) is advanced by whoever drives
    it: the in-process fake port in virtual time, the pty server in real time."""

    def __init__(self, servos: Iterable[SimServo], baudrate: int = 1_000_000):
        self.servos: dict[int, SimServo] = {}
        for s in servos:
            if s.id in self.servos:
                raise ValueError(f"two simulated servos with id {s.id}")
            self.servos[s.id] = s
        self.baudrate = baudrate
        self.now = 0.0
        self._phys_time = 0.0
        self.stats = ChainStats()
        self.faults = _Faults()
        self.lock = threading.RLock()
        self._parser = PacketParser()

    @classmethod
    def from_rig(cls, rig: RigConfig, baudrate: int | None = None, *, return_delay_us: int | None = None,
                 operating_mode: int = 3) -> "SimChain":
        """A chain that matches the rig: its ids and models, horns centred, resting at neutral."""
        baud = baudrate or rig.bus.baudrate
        servos = []
        for s in rig.servos:
            spec = model_spec(s.model)
            tick = ServoUnits.for_servo(s, spec).to_ticks(s.neutral)
            servos.append(SimServo(s.id, spec, position_tick=tick, baud_reg=BAUD_REG.get(baud, 3),
                                   return_delay_us=rig.bus.return_delay_us if return_delay_us is None
                                   else return_delay_us, operating_mode=operating_mode))
        return cls(servos, baud)

    def servo(self, dxl_id: int) -> SimServo:
        """A servo, brought up to the chain's clock."""
        with self.lock:
            self._catch_up()
            return self.servos[dxl_id]

    # -- faults --
    def drop_replies(self, dxl_id: int, count: int = 1) -> None:
        with self.lock:
            self.faults.drop[dxl_id] += count

    def delay_replies(self, dxl_id: int, seconds: float, count: int = 1) -> None:
        """The next ``count`` replies of ``dxl_id`` come ``seconds`` late (and the replies after
        them in the same transfer with them): a host that is slow to deliver what the servo sent
        (a USB latency timer, a busy tty layer)."""
        with self.lock:
            self.faults.late[dxl_id] += count
            self.faults.late_s[dxl_id] = float(seconds)

    def lose_write_status(self, dxl_id: int, reg: Reg, value: int | None = None) -> None:
        """From now on ``dxl_id`` does every WRITE to ``reg`` (of ``value``, its first data byte,
        when given) but sends no status packet for it: a reply lost after the write took effect,
        the worst case for the host (a torque-on that did switch the servo on). Reads of the
        register, writes of other values and other servos answer as before. Each withheld reply is
        counted in ``faults.lost_status[dxl_id]``."""
        with self.lock:
            self.faults.silent_writes[(dxl_id, self.servos[dxl_id].spec.addr(reg)[0])] = value

    def _write_status_lost(self, dxl_id: int, addr: int, data: bytes) -> bool:
        key = (dxl_id, addr)
        if key not in self.faults.silent_writes:
            return False
        value = self.faults.silent_writes[key]
        if value is not None and data[0] != value:
            return False
        self.faults.lost_status[dxl_id] += 1
        return True

    def corrupt_replies(self, dxl_id: int, count: int = 1) -> None:
        with self.lock:
            self.faults.corrupt[dxl_id] += count

    def hardware_error(self, dxl_id: int, kind: str) -> None:
        """Raise a hardware-error bit (overheating, overload, input_voltage, ...) as the servo would."""
        with self.lock:
            self.servos[dxl_id].raise_hardware_error(kind)

    def vanish(self, dxl_id: int, at: float | None = None) -> None:
        """The servo stops answering (now, or when the clock reaches ``at``)."""
        with self.lock:
            if at is None:
                self.faults.vanished.add(dxl_id)
            else:
                self.faults.vanish_at[dxl_id] = at

    def fire_watchdogs(self) -> None:
        """Every servo with its Bus Watchdog armed and torque on stops now, as if the host had
        gone quiet for the watchdog time, while the host itself saw no gap: what a pty's tty
        worker, stalled on a loaded machine, does when it hands the servos 100 ms of packets late
        and at once (the host's own clock, which triggers its recovery, saw no stall)."""
        with self.lock:
            self._catch_up()
            for s in self.servos.values():
                if s._watchdog_deadline() is not None:
                    s._fire_watchdog()

    def is_present(self, dxl_id: int) -> bool:
        return dxl_id in self.servos and dxl_id not in self.faults.vanished

    # -- time --
    def advance_to(self, t: float) -> None:
        """Move the clock on; the servos catch up lazily, when next looked at."""
        with self.lock:
            self.now = max(self.now, t)

    def _catch_up(self) -> None:
        if self.now <= self._phys_time:
            return
        for s in self.servos.values():
            s.advance(self.now - self._phys_time, PHYSICS_STEP_S)
        self._phys_time = self.now
        for i, when in list(self.faults.vanish_at.items()):
            if self.now >= when:
                self.faults.vanished.add(i)
                del self.faults.vanish_at[i]

    def wire_time(self, n_bytes: int) -> float:
        return n_bytes * 10.0 / self.baudrate

    # -- the bus --
    def process(self, data: bytes, host_baud: int | None = None) -> list[tuple[float, bytes]]:
        """Receive bytes from the host (starting at ``now``); returns the status packets as
        (time the last byte arrives, bytes), in wire order."""
        with self.lock:
            self._catch_up()
            self.stats.bytes_in += len(data)
            t = self.now + self.wire_time(len(data))
            self.stats.wire_time_s += self.wire_time(len(data))
            if host_baud is not None and host_baud != self.baudrate:
                self.stats.baud_mismatch_bytes += len(data)  # framing errors: nothing parses
                return []
            out = []
            for pkt in self._parser.feed(data):
                self.stats.packets[pkt.name] += 1
                for servo, reply in self._handle(pkt):
                    rdt = servo.return_delay_s
                    if self.faults.late[servo.id] > 0:
                        self.faults.late[servo.id] -= 1
                        t += self.faults.late_s[servo.id]
                    t += rdt + self.wire_time(len(reply))
                    self.stats.wire_time_s += rdt + self.wire_time(len(reply))
                    self.stats.bytes_out += len(reply)
                    out.append((t, reply))
            return out

    def _reply(self, servo: SimServo, err: int = 0, params: bytes = b"") -> list[tuple[SimServo, bytes]]:
        i = servo.id
        if self.faults.drop[i] > 0:
            self.faults.drop[i] -= 1
            self.stats.dropped += 1
            return []
        corrupt = self.faults.corrupt[i] > 0
        if corrupt:
            self.faults.corrupt[i] -= 1
            self.stats.corrupted += 1
        return [(servo, build_status(i, servo.error_byte(err), params, corrupt=corrupt))]

    def _write(self, servo: SimServo, addr: int, data: bytes) -> int:
        err = servo.write(addr, data)
        if not err and addr == servo.spec.addr(Reg.GOAL_POSITION)[0]:
            self.stats.goal_written(servo.id, self.now)
        return err

    def _handle(self, pkt: Packet) -> list[tuple[SimServo, bytes]]:
        broadcast = pkt.id == BROADCAST_ID
        if not pkt.crc_ok:
            self.stats.crc_errors += 1
            if broadcast or not self.is_present(pkt.id):
                return []
            return self._reply(self.servos[pkt.id], ERR_CRC)
        if not broadcast and not self.is_present(pkt.id):
            return []
        for i in (self.servos if broadcast else (pkt.id,)):
            if self.is_present(i):
                self.servos[i].feed()
        p = pkt.params
        if pkt.instruction == PING:
            targets = [self.servos[i] for i in sorted(self.servos) if self.is_present(i)] if broadcast \
                else [self.servos[pkt.id]]
            out = []
            for s in targets:
                out += self._reply(s, 0, bytes(s.mem[0:2]) + bytes([s.mem[6]]))
            return out
        if pkt.instruction == SYNC_WRITE:
            if len(p) < 4:
                return []
            addr, size = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
            body = p[4:]
            for k in range(0, len(body) - size + 1, size + 1):
                i = body[k]
                if self.is_present(i):
                    self._write(self.servos[i], addr, body[k + 1:k + 1 + size])
            return []
        if pkt.instruction == SYNC_READ:
            if not broadcast or len(p) < 4:
                return []
            addr, size = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
            out = []
            for i in p[4:]:
                if self.is_present(i):
                    err, data = self.servos[i].read(addr, size)
                    out += self._reply(self.servos[i], err, data)
            return out
        targets = [self.servos[i] for i in sorted(self.servos) if self.is_present(i)] if broadcast \
            else [self.servos[pkt.id]]
        if pkt.instruction == READ:
            if broadcast or len(p) != 4:
                return [] if broadcast else self._reply(targets[0], ERR_DATA_LENGTH)
            s = targets[0]
            addr, size = int.from_bytes(p[0:2], "little"), int.from_bytes(p[2:4], "little")
            self.stats.reads[(addr, size)] += 1
            err, data = s.read(addr, size)
            return self._reply(s, err, data)
        if pkt.instruction == WRITE:
            if len(p) < 3:
                return [] if broadcast else self._reply(targets[0], ERR_DATA_LENGTH)
            addr = int.from_bytes(p[0:2], "little")
            out = []
            for s in targets:
                err = self._write(s, addr, p[2:])
                if broadcast or s.status_return_level < 2 or self._write_status_lost(s.id, addr, p[2:]):
                    continue
                out += self._reply(s, err)
            return out
        if pkt.instruction == REBOOT:
            out = [] if broadcast else self._reply(targets[0])
            for s in targets:
                s.reboot()
            return out
        return [] if broadcast else self._reply(targets[0], ERR_INSTRUCTION)
