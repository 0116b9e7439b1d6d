"""The Dynamixel bus over dynamixel_sdk (Protocol 2.0): ping, read, write, sync write, sync read.

Two errors at the wire: no reply or a garbled one -> :class:`CommError`; the servo answered with
an error -> :class:`ServoFaultError`. Both name the servo, the register and the tries, and say
what to check. SDK traps handled here:

- an exception inside a transfer (a pulled USB cable) leaves ``port.is_using`` True and every
  later call "busy": each call recovers the port and chains the cause;
- ``GroupSyncRead.rxPacket`` stops at the first missing reply (one absent servo fails the
  whole group, and the servos after it are lost too, since ``readRx`` throws away packets of
  other ids) and drops the status error byte with its hardware-alert bit: :class:`SyncReader`
  sends with the SDK's GroupSyncRead but receives each status packet itself, by id.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar, runtime_checkable

from dynamixel_sdk import GroupSyncRead as SdkGroupSyncRead
from dynamixel_sdk import GroupSyncWrite as SdkGroupSyncWrite
from dynamixel_sdk import PacketHandler as sdk_packet_handler
from dynamixel_sdk.robotis_def import BROADCAST_ID, COMM_PORT_BUSY, COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS

from robot.backend import fault_kinds
from robot.dynamixel.sdk import PacketHandler, PortHandler
from robot.dynamixel.tables import EEPROM_END, GOAL_REGS, ModelSpec, Reg
from robot.errors import CommError, ServoFaultError

log = logging.getLogger(__name__)

ALERT_BIT = 0x80
_PKT_ID, _PKT_ERROR, _PKT_DATA = 4, 8, 9
# The resynchronising read (``DynamixelBus._resync``): this many bytes from the ID register, a
# read no other request makes (registers are 1, 2 or 4 bytes) whose reply starts with the id.
_RESYNC_BYTES = 3
_RANGE_HINT = " (the value is outside the servo's range or position limits)"
# The e-Manual's answer to a goal written after the servo's Bus Watchdog fired (address 98) is a
# Data Range error too, whatever the value: on a goal register that is the likelier cause.
_GOAL_RANGE_HINT = (" (the servo's Bus Watchdog fired: the host's packets did not reach it for longer than its "
                    "watchdog time, and goals are refused until it is cleared, as switching torque on does; or "
                    "the value is outside the servo's range or position limits)")
# An Access error on the X series: an EEPROM write while torque is on; on a RAM register, taken for
# a goal refused after the servo's Bus Watchdog fired (the simulated servo answered that until
# session 28; the e-Manual's answer is a Data Range error, _GOAL_RANGE_HINT).
_EEPROM_LOCKED_HINT = " (EEPROM registers are locked while torque is on: disable torque first)"
_WATCHDOG_FIRED_HINT = (" (the servo's Bus Watchdog fired: the host sent nothing for longer than its "
                        "watchdog time, and goals are refused until it is re-armed, as switching torque on does)")
_GOAL_NAMES = frozenset(r.value for r in GOAL_REGS)
T = TypeVar("T")


def who(names: Mapping[int, str], dxl_id: int) -> str:
    name = names.get(dxl_id)
    return f"servo {name} (id {dxl_id})" if name else f"servo id {dxl_id}"


def _param_length(rx: list[int]) -> int:
    """Error byte + data bytes of a status packet, from its length field."""
    return (rx[5] | (rx[6] << 8)) - 3


def to_bytes(value: int, size: int) -> list[int]:
    return [(value >> (8 * i)) & 0xFF for i in range(size)]


def from_bytes(data: Iterable[int]) -> int:
    return sum(b << (8 * i) for i, b in enumerate(data))


@runtime_checkable
class Bus(Protocol):
    """What DynamixelBackend needs of a bus: DynamixelBus over the SDK, or the bus-level fake."""
    models: dict[int, ModelSpec]
    names: dict[int, str]
    stats: "BusStats"

    @property
    def baudrate(self) -> int: ...
    def set_baudrate(self, baudrate: int) -> bool: ...
    def close(self) -> None: ...
    def free_port(self) -> None: ...
    def ping(self, dxl_id: int, retries: int | None = None) -> int: ...
    def broadcast_ping(self) -> dict[int, tuple[int, int]]: ...
    def read(self, dxl_id: int, reg: Reg, *, raise_alert: bool = True, retries: int | None = None) -> int: ...
    def write(self, dxl_id: int, reg: Reg, value: int, *, raise_alert: bool = True) -> None: ...
    def broadcast_write(self, reg: Reg, value: int, model: ModelSpec) -> None: ...
    def hardware_error(self, dxl_id: int) -> int: ...
    def reboot(self, dxl_id: int) -> None: ...
    def sync_writer(self, reg: Reg, ids: Iterable[int]) -> Any: ...
    def sync_reader(self, first: Reg, last: Reg, ids: Iterable[int]) -> Any: ...


@dataclass
class BusStats:
    """What the bus saw. Per servo id: replies that never came (``timeouts``), replies that came
    garbled (``corrupt``: a bad CRC or cut short) and status packets with the hardware-alert bit
    (``alerts``); ``port_failures``: transfers the serial port itself failed (an OS error);
    ``cut_reads``/``late_replies``: group reads left open over a tick's end (the next goal
    write was due), and the replies they took in a later tick."""
    transfers: int = 0
    retries: int = 0
    missing_replies: int = 0
    corrupt_replies: int = 0
    port_recoveries: int = 0
    port_failures: int = 0
    cut_reads: int = 0        # group reads still open when the tick's budget ended
    late_replies: int = 0     # replies of those reads taken in a later tick
    stale_replies: int = 0    # replies of earlier tries thrown away after a retry (``_resync``)
    timeouts: Counter[int] = field(default_factory=Counter)
    corrupt: Counter[int] = field(default_factory=Counter)
    alerts: Counter[int] = field(default_factory=Counter)

    def failed(self, dxl_id: int | None, result: int) -> str:
        """Count a failed transfer; returns its cause: timeout | corrupt | busy."""
        if result == COMM_RX_CORRUPT:
            self.corrupt_replies += 1
            if dxl_id is not None:
                self.corrupt[dxl_id] += 1
            return "corrupt"
        if result == COMM_PORT_BUSY:
            return "busy"
        if dxl_id is not None:
            self.timeouts[dxl_id] += 1
        return "timeout"

    def as_dict(self) -> dict[str, Any]:
        return {"transfers": self.transfers, "retries": self.retries, "missing_replies": self.missing_replies,
                "corrupt_replies": self.corrupt_replies, "port_recoveries": self.port_recoveries,
                "port_failures": self.port_failures, "cut_reads": self.cut_reads,
                "late_replies": self.late_replies, "timeouts": dict(self.timeouts),
                "corrupt": dict(self.corrupt), "alerts": dict(self.alerts)}


# Each SDK call normalised to (value, result, status error byte) for the one retry loop.
Transfer = Callable[[], tuple[Any, int, int]]


class DynamixelBus:
    """Register access by name over one port. ``models`` maps id -> ModelSpec (for addresses);
    ``names`` maps id -> servo name (for messages)."""

    def __init__(self, port: PortHandler, models: Mapping[int, ModelSpec], *, names: Mapping[int, str] | None = None,
                 retries: int = 2, packet_handler: PacketHandler | None = None):
        self.port = port
        self.ph: PacketHandler = packet_handler or sdk_packet_handler(2.0)
        self.models = dict(models)
        self.names = dict(names or {})
        self.retries = retries
        self.stats = BusStats()

    def who(self, dxl_id: int) -> str:
        return who(self.names, dxl_id)

    @property
    def baudrate(self) -> int:
        return int(self.port.getBaudRate())

    def set_baudrate(self, baudrate: int) -> bool:
        return bool(self.port.setBaudRate(baudrate))

    def close(self) -> None:
        self.port.closePort()

    def free_port(self) -> None:
        """Clear a transfer an interrupt cut short (the SDK's in-use flag, stale input)."""
        self._recover()

    def sync_writer(self, reg: Reg, ids: Iterable[int]) -> "SyncWriter":
        return SyncWriter(self, reg, ids)

    def sync_reader(self, first: Reg, last: Reg, ids: Iterable[int]) -> "SyncReader":
        return SyncReader(self, first, last, ids)

    def _guard(self, what: str, dxl_id: int | None, fn: Callable[..., T], *args: Any) -> T:
        """Call the SDK; an exception mid-transfer recovers the port and becomes a CommError
        (cause ``port``: the whole bus, not the servo that was being addressed)."""
        self.stats.transfers += 1
        try:
            return fn(*args)
        except (KeyboardInterrupt, SystemExit):
            # Ctrl-C or a signal mid-transfer: free the port so the safe stop that follows can
            # still reach the servos (the SDK would answer "port in use" to every later call).
            self._recover()
            raise
        except Exception as e:  # noqa: BLE001 - pyserial and OS errors alike end the transfer
            self.stats.port_failures += 1
            self._recover()
            at = f" (addressing {self.who(dxl_id)})" if dxl_id is not None else ""
            raise CommError(f"{what}{at}: the serial port failed ({type(e).__name__}: {e}); the whole bus is "
                            f"unreachable: check the USB cable, that the adapter is still at "
                            f"{self.port.port_name} and that no other program uses it", cause="port") from e

    def _recover(self) -> None:
        self.stats.port_recoveries += 1
        recover = getattr(self.port, "recover", None)
        if recover is not None:
            recover()
        else:
            self.port.is_using = False

    def _drain(self) -> None:
        """After a failed transfer, let a late reply arrive and throw it away, so it cannot be
        taken for the answer to the next request (the SDK matches replies by id only)."""
        self.port.is_using = False
        wait_ms = max(2.0, 2.0 * float(getattr(self.port, "latency_ms", 16.0)))
        self.port.setPacketTimeoutMillis(wait_ms)
        while not self.port.isPacketTimeout():
            self.port.readPort(1024)
        self.port.clearPort()

    def _resync(self, dxl_id: int) -> None:
        """After a transfer that needed a retry: the failed tries' replies may still be on their way
        (later than ``_drain`` waits: a servo, or a host, slow for a moment), and the reply a try
        took may have been an earlier try's. Replies carry no register, so a late reply to a read
        of MIN_POSITION_LIMIT was taken for the next read's answer of the same size (a rig refused
        with "EEPROM limits 0..0" under load). The servo answers in order: read ``_RESYNC_BYTES``
        from its ID register and throw away every status packet before that reply; without it
        (the servo fell silent again), ``_drain``."""
        model = self.models.get(dxl_id)
        if model is None:
            return
        addr = model.addr(Reg.ID)[0]

        def call() -> tuple[None, int, int]:
            result = self.ph.readTx(self.port, dxl_id, addr, _RESYNC_BYTES)
            while result == COMM_SUCCESS:
                rx, result = self.ph.rxPacket(self.port, False)
                if result == COMM_SUCCESS and rx[_PKT_ID] == dxl_id and \
                        _param_length(rx) == _RESYNC_BYTES + 1 and rx[_PKT_DATA] == dxl_id:
                    return None, COMM_SUCCESS, 0
                if result == COMM_SUCCESS:
                    self.stats.stale_replies += 1
            return None, result, 0

        if self._guard("resync", dxl_id, call)[1] != COMM_SUCCESS:
            self._drain()

    def _transfer(self, what: str, dxl_id: int, register: str | None, call: Transfer,
                  tries: int | None = None) -> tuple[Any, int]:
        """The one retry loop: run ``call`` up to ``tries`` times (default: 1 + ``retries``);
        returns (value, status error byte) of the first that gets a status packet, else raises a
        CommError saying whether the replies never came or came garbled."""
        tries = self.retries + 1 if tries is None else max(1, tries)
        causes: list[str] = []
        result = COMM_RX_TIMEOUT
        for attempt in range(tries):
            if attempt:
                self.stats.retries += 1
            value, result, error = self._guard(what, dxl_id, call)
            if result == COMM_SUCCESS:
                if attempt:
                    self._resync(dxl_id)
                return value, error
            causes.append(self.stats.failed(dxl_id, result))
            if result == COMM_PORT_BUSY:
                self._recover()
            else:
                self._drain()
        raise self._comm_error(what, dxl_id, result, causes, register)

    def _comm_error(self, what: str, dxl_id: int, result: int, causes: list[str], register: str | None) -> CommError:
        n = len(causes)
        if causes and all(c == "corrupt" for c in causes):
            cause, why = "corrupt", (f"{n} garbled repl{'y' if n == 1 else 'ies'} (bad CRC or cut short): noise "
                                     f"on the data line, a loose connector or a device at another baud")
        else:
            cause, why = "timeout", (f"no status packet after {n} tr{'y' if n == 1 else 'ies'} "
                                     f"({self.ph.getTxRxResult(result).removeprefix('[TxRxResult] ')}); check "
                                     f"its power and cable, its id and the baud rate ({self.port.getBaudRate()})")
        return CommError(f"{self.who(dxl_id)}: {what} failed: {why}", servo=self.names.get(dxl_id),
                         servo_id=dxl_id, register=register, cause=cause)

    def check_status(self, dxl_id: int, error: int, what: str, register: str | None, *,
                     raise_alert: bool = True) -> None:
        """Raise for a status packet's error byte: an instruction error always (the servo did
        not do it), the hardware-alert bit only with ``raise_alert`` (the servo did what it was
        told and reports a fault beside it: a torque-off it confirms is confirmed)."""
        if error & ALERT_BIT:
            self.stats.alerts[dxl_id] += 1
            if raise_alert:
                bits = self.hardware_error(dxl_id)
                kinds = fault_kinds(bits) or ["hardware"]
                raise ServoFaultError(f"{self.who(dxl_id)}: hardware error {', '.join(kinds)} "
                                      f"(Hardware Error Status 0x{bits:02X}) during {what}; the servo has "
                                      f"shut down: find the cause, then reboot it (nsa servo reboot --id {dxl_id})",
                                      servo=self.names.get(dxl_id), servo_id=dxl_id, register=register,
                                      kind=kinds[0])
        err = error & ~ALERT_BIT
        if err:
            text = self.ph.getRxPacketError(err).removeprefix("[RxPacketError] ")
            raise ServoFaultError(f"{self.who(dxl_id)}: {what} refused: {text}{self._hint(dxl_id, err, register)}",
                                  servo=self.names.get(dxl_id), servo_id=dxl_id, register=register,
                                  kind="instruction")

    def _hint(self, dxl_id: int, err: int, register: str | None) -> str:
        if err == 4:
            return _GOAL_RANGE_HINT if register in _GOAL_NAMES else _RANGE_HINT
        if err != 7:
            return ""
        if register is None or dxl_id not in self.models:
            return _EEPROM_LOCKED_HINT
        try:
            addr, _ = self.models[dxl_id].addr(Reg(register))
        except (KeyError, ValueError):
            return _EEPROM_LOCKED_HINT
        return _EEPROM_LOCKED_HINT if addr < EEPROM_END else _WATCHDOG_FIRED_HINT

    def hardware_error(self, dxl_id: int) -> int:
        """Hardware Error Status, read without the alert check (which would recurse); 0xFF when
        it cannot be read."""
        addr, size = self.models[dxl_id].addr(Reg.HARDWARE_ERROR_STATUS)
        try:
            data, _ = self._transfer("read hardware_error_status", dxl_id, Reg.HARDWARE_ERROR_STATUS.value,
                                     lambda: self.ph.readTxRx(self.port, dxl_id, addr, size))
        except CommError:
            return 0xFF
        return from_bytes(data)

    # -- single servo --
    def ping(self, dxl_id: int, retries: int | None = None) -> int:
        """The model number; CommError if the servo does not answer."""
        model, error = self._transfer("PING", dxl_id, None, lambda: self.ph.ping(self.port, dxl_id),
                                      None if retries is None else retries + 1)
        self.check_status(dxl_id, error, "PING", None, raise_alert=False)
        return int(model)

    def broadcast_ping(self) -> dict[int, tuple[int, int]]:
        """{id: (model number, firmware)} of every servo that answers (waits ~0.8 s: the SDK's
        fixed window for 253 ids)."""
        data, result = self._guard("broadcast PING", None, self.ph.broadcastPing, self.port)
        return {i: (v[0], v[1]) for i, v in data.items()}

    def read(self, dxl_id: int, reg: Reg, *, raise_alert: bool = True, retries: int | None = None) -> int:
        addr, size = self.models[dxl_id].addr(reg)
        data, error = self._transfer(f"read {reg.value}", dxl_id, reg.value,
                                     lambda: self._read_raw(dxl_id, addr, size),
                                     None if retries is None else retries + 1)
        self.check_status(dxl_id, error, f"read {reg.value}", reg.value, raise_alert=raise_alert)
        return from_bytes(data)

    def _read_raw(self, dxl_id: int, addr: int, size: int) -> tuple[list[int], int, int]:
        """READ with a status packet checked for its length, not only its id."""
        result = self.ph.readTx(self.port, dxl_id, addr, size)
        if result != COMM_SUCCESS:
            self.port.is_using = False
            return [], result, 0
        while True:
            rx, result = self.ph.rxPacket(self.port, False)
            if result != COMM_SUCCESS:
                return [], result, 0
            if rx[_PKT_ID] == dxl_id:
                break
        if _param_length(rx) != size + 1 and not rx[_PKT_ERROR] & ~ALERT_BIT:
            return [], COMM_RX_CORRUPT, 0
        return list(rx[_PKT_DATA:_PKT_DATA + size]), COMM_SUCCESS, rx[_PKT_ERROR]

    def write(self, dxl_id: int, reg: Reg, value: int, *, raise_alert: bool = True) -> None:
        addr, size = self.models[dxl_id].addr(reg)
        data = to_bytes(value, size)

        def call() -> tuple[None, int, int]:
            result, error = self.ph.writeTxRx(self.port, dxl_id, addr, size, data)
            return None, result, error
        _, error = self._transfer(f"write {reg.value}={value}", dxl_id, reg.value, call)
        self.check_status(dxl_id, error, f"write {reg.value}={value}", reg.value, raise_alert=raise_alert)

    def broadcast_write(self, reg: Reg, value: int, model: ModelSpec) -> None:
        """Write one register on every servo at once (no status packets: nothing to wait for)."""
        addr, size = model.addr(reg)
        result = self._guard(f"broadcast write {reg.value}", None, self.ph.writeTxOnly, self.port,
                             BROADCAST_ID, addr, size, to_bytes(value, size))
        if result != COMM_SUCCESS:
            raise CommError(f"broadcast write {reg.value}={value} could not be sent "
                            f"({self.ph.getTxRxResult(result)}); check the USB cable", register=reg.value,
                            cause="port")

    def reboot(self, dxl_id: int) -> None:
        """REBOOT (Protocol 2.0, 0x08): clears hardware errors; the servo comes back torque off."""
        def call() -> tuple[None, int, int]:
            result, error = self.ph.reboot(self.port, dxl_id)
            return None, result, error
        self._transfer("REBOOT", dxl_id, None, call, 1)


class SyncWriter:
    """One GroupSyncWrite of a register for a fixed set of servos: one packet per frame;
    ``sent`` counts the packets sent."""

    def __init__(self, bus: DynamixelBus, reg: Reg, ids: Iterable[int]):
        self.bus, self.reg = bus, reg
        self.sent = 0
        self.ids = list(ids)
        addr, self.size = bus.models[self.ids[0]].addr(reg)
        self.group = SdkGroupSyncWrite(bus.port, bus.ph, addr, self.size)
        for i in self.ids:
            self.group.addParam(i, to_bytes(0, self.size))

    def set(self, dxl_id: int, value: int) -> None:
        """Change one servo's value for the next write without sending."""
        self.group.changeParam(dxl_id, to_bytes(value, self.size))

    def write(self, values: Mapping[int, int]) -> None:
        for i, v in values.items():
            self.set(i, v)
        result = self.bus._guard(f"sync write {self.reg.value}", None, self.group.txPacket)
        if result == COMM_PORT_BUSY:
            self.bus._recover()
            result = self.bus._guard(f"sync write {self.reg.value}", None, self.group.txPacket)
        if result != COMM_SUCCESS:
            raise CommError(f"sync write of {self.reg.value} to ids {self.ids} could not be sent "
                            f"({self.bus.ph.getTxRxResult(result)}); check the USB cable", register=self.reg.value)
        self.sent += 1


@dataclass
class SyncResult:
    data: dict[int, int] = field(default_factory=dict)    # id -> register block as an int
    raw: dict[int, list[int]] = field(default_factory=dict)
    errors: dict[int, int] = field(default_factory=dict)  # id -> status error byte (non-zero only)
    missing: list[int] = field(default_factory=list)      # no usable reply (timeout or garbled)
    corrupt: list[int] = field(default_factory=list)      # of those, the ones whose reply came garbled
    # collect's budget ran out before the replies' own timeouts: the read is still open, the
    # replies not yet in are late, not (yet) known to be silent
    cut: bool = False


class RegisterBlock:
    """A block of registers read together from a set of servos; ``field`` cuts one register
    out of a servo's bytes. Shared by the SDK reader and the bus-level fake."""

    def __init__(self, models: Mapping[int, ModelSpec], first: Reg, last: Reg, ids: Iterable[int]):
        self.models = models
        ids = list(ids)
        spec = models[ids[0]]
        a0, _ = spec.addr(first)
        a1, s1 = spec.addr(last)
        self.start, self.length = a0, a1 + s1 - a0
        self.ids: list[int] = []
        for i in ids:
            self.add(i)

    def add(self, dxl_id: int) -> None:
        if dxl_id not in self.ids:
            self.ids.append(dxl_id)

    def remove(self, dxl_id: int) -> None:
        if dxl_id in self.ids:
            self.ids.remove(dxl_id)

    def field(self, res: SyncResult, dxl_id: int, reg: Reg) -> int:
        addr, size = self.models[dxl_id].addr(reg)
        return from_bytes(res.raw[dxl_id][addr - self.start: addr - self.start + size])


class SyncReader(RegisterBlock):
    """SYNC_READ of a register block, sent with the SDK's GroupSyncRead and received per id."""

    def __init__(self, bus: DynamixelBus, first: Reg, last: Reg, ids: Iterable[int]):
        self.bus = bus
        ids = list(ids)
        a0, _ = bus.models[ids[0]].addr(first)
        a1, s1 = bus.models[ids[0]].addr(last)
        self.group = SdkGroupSyncRead(bus.port, bus.ph, a0, a1 + s1 - a0)
        self._open = self._was_cut = False
        super().__init__(bus.models, first, last, ids)

    def add(self, dxl_id: int) -> None:
        if dxl_id not in self.ids:
            self.group.addParam(dxl_id)
        super().add(dxl_id)

    def remove(self, dxl_id: int) -> None:
        if dxl_id in self.ids:
            self.group.removeParam(dxl_id)
        super().remove(dxl_id)

    def read(self, budget_ms: float | None = None) -> SyncResult:
        """Every servo's block: ``request()`` then ``collect(budget_ms)``."""
        self.request()
        return self.collect(budget_ms)

    def request(self) -> None:
        """Send the SYNC_READ; the replies are taken by ``collect``. Until they all came or
        timed out, the port keeps what arrives (``keep_input``: a goal write between does not
        throw the replies away)."""
        self._res, self._pending = SyncResult(), set(self.ids)
        self._open = self._was_cut = False
        if not self.ids:
            return
        bus = self.bus
        result = bus._guard("sync read", None, self.group.txPacket)
        if result != COMM_SUCCESS:
            bus._recover()
            self._res.missing = list(self.ids)
            self._pending = set()
            return
        self._open = True
        self._t_last = bus.port.getCurrentTime()
        port: Any = bus.port  # keep_input: NsaPortHandler's, set on the SDK's port too (harmless there)
        port.keep_input = True

    def collect(self, budget_ms: float | None = None) -> SyncResult:
        """Take the replies of the SYNC_READ ``request`` sent, each within its own timeout from
        the one before (as the SDK's). ``budget_ms``: return within this, whatever those
        timeouts (the next goal write is due); if replies are still to come the result has
        ``cut`` set and the read stays open: call ``collect`` again, next tick."""
        res, pending = self._res, self._pending
        if not self._open:
            return res
        bus = self.bus
        port: Any = bus.port  # the SDK's packet_start_time/packet_timeout, set as rxPacket reads them
        # only a port that can give back half a reply (NsaPortHandler.unread) can be cut
        end = None if budget_ms is None or not hasattr(port, "unread") else port.getCurrentTime() + budget_ms
        res.cut = False
        while pending:
            port.setPacketTimeout(11 + self.length)
            port.packet_start_time = self._t_last   # each reply's timeout runs from the one before
            cut = end is not None and self._t_last + port.packet_timeout > end
            if cut and end is not None:
                port.packet_timeout = end - self._t_last
            rx, result = bus._guard("sync read", None, bus.ph.rxPacket, bus.port, False)
            if result != COMM_SUCCESS:
                if cut and port.isPacketTimeout():
                    # the budget ended, not the reply's own timeout: the rest is still to come
                    port.unread(rx)
                    port.is_using = False
                    res.cut = True
                    if not self._was_cut:
                        self._was_cut = True
                        bus.stats.cut_reads += 1
                    return res
                if result == COMM_RX_TIMEOUT:
                    break
                # garbled: the id byte still says (most likely) whose it was
                sid = rx[_PKT_ID] if len(rx) > _PKT_ID and rx[_PKT_ID] in pending else None
                bus.stats.failed(sid, result)
                if sid is not None:
                    res.corrupt.append(sid)
                self._t_last = port.getCurrentTime()
                continue
            self._t_last = port.getCurrentTime()
            dxl_id = rx[_PKT_ID]
            if dxl_id not in pending:
                continue
            pending.discard(dxl_id)
            data = list(rx[_PKT_DATA:_PKT_DATA + self.length])
            if _param_length(rx) != self.length + 1:  # a late reply to something else
                bus.stats.failed(None, COMM_RX_CORRUPT)
                pending.add(dxl_id)
                continue
            if self._was_cut:
                bus.stats.late_replies += 1
            res.raw[dxl_id] = data
            res.data[dxl_id] = from_bytes(data)
            if rx[_PKT_ERROR]:
                res.errors[dxl_id] = rx[_PKT_ERROR]
        self.abandon()
        res.missing = [i for i in self.ids if i in pending]
        if res.missing and end is None:
            # (with a budget the next goal write is due: no waiting for late replies here; the
            # next transmission drops what has come, and a reply checks its id and length)
            bus._drain()
        for i in res.missing:
            if i not in res.corrupt:
                bus.stats.timeouts[i] += 1
        bus.stats.missing_replies += len(res.missing)
        return res

    def abandon(self) -> None:
        """Stop waiting for this read's replies (what comes later is thrown away as stale)."""
        self._open = False
        port: Any = self.bus.port
        port.keep_input = False
        port.is_using = False

    @property
    def open(self) -> bool:
        """A read ``collect`` returned from with replies still to come."""
        return self._open
