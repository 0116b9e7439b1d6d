"""The bus-level fake: the :class:`robot.dynamixel.bus.Bus` surface straight onto the simulated
servos' control tables — no packets, no SDK, no wire time. For testing what sits above the
bus (the backend's units, calibration, schedules and fault diagnosis) quickly, and for faults
that are awkward at the byte level (a read that raises on one register)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from robot.dynamixel.bus import BusStats, RegisterBlock, SyncResult, from_bytes, to_bytes, who
from robot.dynamixel.tables import MODEL_BY_NUMBER, ModelSpec, Reg
from robot.errors import CommError, ServoFaultError
from robot.simulated.chain import SimChain
from robot.simulated.protocol import ERR_ALERT


class FakeBus:
    """A Bus over a SimChain's servos (their physics and faults: ``vanish``, hardware errors)."""

    def __init__(self, chain: SimChain, models: Mapping[int, ModelSpec] | None = None,
                 names: Mapping[int, str] | None = None):
        self.chain = chain
        self.models = dict(models) if models is not None else \
            {i: MODEL_BY_NUMBER[s.spec.model_number] for i, s in chain.servos.items()}
        self.names = dict(names or {})
        self.stats = BusStats()
        self._baud = chain.baudrate
        self.closed = False

    def who(self, dxl_id: int) -> str:
        return who(self.names, dxl_id)

    @property
    def baudrate(self) -> int:
        return self._baud

    def set_baudrate(self, baudrate: int) -> bool:
        self._baud = baudrate
        return True

    def close(self) -> None:
        self.closed = True

    def free_port(self) -> None:
        """No port to free: the fake has no transfer in flight between calls."""

    def _servo(self, dxl_id: int, what: str, register: str | None = None):
        self.stats.transfers += 1
        if self._baud != self.chain.baudrate or not self.chain.is_present(dxl_id):
            self.stats.missing_replies += 1
            self.stats.timeouts[dxl_id] += 1
            raise CommError(f"{self.who(dxl_id)}: {what}: no reply (bus-level fake)", servo=self.names.get(dxl_id),
                            servo_id=dxl_id, register=register, cause="timeout")
        servo = self.chain.servo(dxl_id)
        servo.feed()
        return servo

    def _status(self, dxl_id: int, err: int, what: str, register: str | None, raise_alert: bool = True) -> None:
        servo = self.chain.servo(dxl_id)
        if servo.hardware_error:
            self.stats.alerts[dxl_id] += 1
        if servo.hardware_error and raise_alert:
            raise ServoFaultError(f"{self.who(dxl_id)}: hardware error during {what}", servo=self.names.get(dxl_id),
                                  servo_id=dxl_id, register=register, kind="hardware")
        if err:
            raise ServoFaultError(f"{self.who(dxl_id)}: {what} refused (error {err})", servo=self.names.get(dxl_id),
                                  servo_id=dxl_id, register=register, kind="instruction")

    def ping(self, dxl_id: int, retries: int | None = None) -> int:
        return self._servo(dxl_id, "PING").get(Reg.MODEL_NUMBER)

    def broadcast_ping(self) -> dict[int, tuple[int, int]]:
        if self._baud != self.chain.baudrate:
            return {}
        return {i: (s.get(Reg.MODEL_NUMBER), s.get(Reg.FIRMWARE_VERSION)) for i, s in self.chain.servos.items()
                if self.chain.is_present(i)}

    def read(self, dxl_id: int, reg: Reg, *, raise_alert: bool = True, retries: int | None = None) -> int:
        servo = self._servo(dxl_id, f"read {reg.value}", reg.value)
        addr, size = self.models[dxl_id].addr(reg)
        err, data = servo.read(addr, size)
        self._status(dxl_id, err, f"read {reg.value}", reg.value, raise_alert)
        return from_bytes(data)

    def write(self, dxl_id: int, reg: Reg, value: int, *, raise_alert: bool = True) -> None:
        servo = self._servo(dxl_id, f"write {reg.value}", reg.value)
        addr, size = self.models[dxl_id].addr(reg)
        self._status(dxl_id, servo.write(addr, bytes(to_bytes(value, size))), f"write {reg.value}", reg.value,
                     raise_alert)

    def broadcast_write(self, reg: Reg, value: int, model: ModelSpec) -> None:
        addr, size = model.addr(reg)
        for i, s in self.chain.servos.items():
            if self.chain.is_present(i):
                s.feed()
                s.write(addr, bytes(to_bytes(value, size)))

    def hardware_error(self, dxl_id: int) -> int:
        return self._servo(dxl_id, "read hardware_error_status").hardware_error

    def reboot(self, dxl_id: int) -> None:
        self._servo(dxl_id, "REBOOT").reboot()

    def sync_writer(self, reg: Reg, ids: Iterable[int]) -> "FakeSyncWriter":
        return FakeSyncWriter(self, reg, ids)

    def sync_reader(self, first: Reg, last: Reg, ids: Iterable[int]) -> "FakeSyncReader":
        return FakeSyncReader(self, first, last, ids)


class FakeSyncWriter:
    def __init__(self, bus: FakeBus, reg: Reg, ids: Iterable[int]):
        self.bus, self.reg = bus, reg
        self.values = {i: 0 for i in ids}
        self.sent = 0

    def set(self, dxl_id: int, value: int) -> None:
        self.values[dxl_id] = value

    def write(self, values: Mapping[int, int]) -> None:
        self.values.update(values)
        self.bus.stats.transfers += 1
        self.sent += 1
        for i, v in self.values.items():
            if self.bus.chain.is_present(i):
                addr, size = self.bus.models[i].addr(self.reg)
                servo = self.bus.chain.servo(i)
                servo.feed()
                servo.write(addr, bytes(to_bytes(v, size)))


class FakeSyncReader(RegisterBlock):
    def __init__(self, bus: FakeBus, first: Reg, last: Reg, ids: Iterable[int]):
        self.bus = bus
        super().__init__(bus.models, first, last, ids)

    open = False   # every read completes at once: no wire here

    def request(self) -> None:
        pass

    def collect(self, budget_ms: float | None = None) -> SyncResult:
        return self.read()

    def abandon(self) -> None:
        pass

    def read(self, budget_ms: float | None = None) -> SyncResult:
        res = SyncResult()
        self.bus.stats.transfers += 1
        for i in self.ids:
            if not self.bus.chain.is_present(i):
                res.missing.append(i)
                continue
            servo = self.bus.chain.servo(i)
            _, data = servo.read(self.start, self.length)
            res.raw[i] = list(data)
            res.data[i] = from_bytes(data)
            if servo.hardware_error:
                res.errors[i] = ERR_ALERT
        self.bus.stats.missing_replies += len(res.missing)
        return res
