"""The bus budget: bytes per cycle and wire time at the baud, and the frame rates it can carry.

Every frame sends one SYNC_WRITE of goal positions; state is read with SYNC_READs at lower
rates. Wire time counts 10 bits per byte (8N1), each servo's Return Delay Time before its reply,
and one USB latency-timer wait per transfer that expects replies. A frame must fit its period
even when every read falls due in it, or the gate would fall behind the motion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from robot.config import WATCHDOG_CHECK_HZ, RigConfig
from robot.errors import SafetyError

# SYNC_WRITE: header(4) id(1) len(2) inst(1) addr(2) size(2) crc(2) + n*(id + data)
SYNC_WRITE_OVERHEAD, SYNC_ID = 14, 1
# SYNC_READ request: the same 14 + n ids; each status reply: header(4) id len(2) inst err crc(2) + data
STATUS_OVERHEAD = 11

# The register blocks the backend reads (bytes per servo) for each state_rate_hz key.
# present current..position; input voltage..temperature; the Bus Watchdog (address 98)
READ_BLOCKS = {"position": 10, "temperature": 3, "watchdog": 1}


@dataclass(frozen=True)
class Transfer:
    name: str
    rate_hz: float
    tx_bytes: int
    rx_bytes: int
    replies: int

    def wire_s(self, baud: int, return_delay_us: float, latency_ms: float) -> float:
        t = (self.tx_bytes + self.rx_bytes) * 10.0 / baud + self.replies * return_delay_us * 1e-6
        return t + (latency_ms * 1e-3 if self.replies else 0.0)


@dataclass(frozen=True)
class BusBudget:
    baudrate: int
    frame_rate: float
    n_servos: int
    return_delay_us: float
    latency_ms: float
    transfers: tuple[Transfer, ...]

    @property
    def period_ms(self) -> float:
        return 1000.0 / self.frame_rate

    def _ms(self, t: Transfer) -> float:
        return 1000.0 * t.wire_s(self.baudrate, self.return_delay_us, self.latency_ms)

    @property
    def worst_cycle_ms(self) -> float:
        """A frame in which every read falls due."""
        return sum(self._ms(t) for t in self.transfers)

    @property
    def mean_cycle_ms(self) -> float:
        return sum(self._ms(t) * min(1.0, t.rate_hz / self.frame_rate) for t in self.transfers)

    @property
    def bytes_per_cycle(self) -> float:
        return sum((t.tx_bytes + t.rx_bytes) * min(1.0, t.rate_hz / self.frame_rate) for t in self.transfers)

    @property
    def utilisation(self) -> float:
        return self.mean_cycle_ms / self.period_ms

    @property
    def max_frame_rate(self) -> float:
        return 1000.0 / self.worst_cycle_ms

    def min_baudrate(self) -> int | None:
        """The slowest standard baud at which this frame rate fits, if any."""
        for b in (57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000):
            if replace(self, baudrate=b).worst_cycle_ms <= self.period_ms:
                return b
        return None

    def row(self) -> dict[str, float | int]:
        return {"baud": self.baudrate, "servos": self.n_servos, "frame_hz": self.frame_rate,
                "bytes_per_cycle": round(self.bytes_per_cycle, 1), "mean_ms": round(self.mean_cycle_ms, 3),
                "worst_ms": round(self.worst_cycle_ms, 3), "period_ms": round(self.period_ms, 3),
                "utilisation": round(self.utilisation, 4), "max_frame_hz": round(self.max_frame_rate, 1),
                "fits": self.worst_cycle_ms <= self.period_ms}

    def check(self) -> None:
        """Refuse, with the numbers, a frame rate the bus cannot carry."""
        if self.worst_cycle_ms <= self.period_ms:
            return
        parts = ", ".join(f"{t.name} {self._ms(t):.2f} ms" for t in self.transfers)
        b = self.min_baudrate()
        fix = f"lower [rig].frame_rate to {math.floor(self.max_frame_rate)} Hz or less"
        if b:
            fix += f", or raise the baud rate to {b}"
        if self.latency_ms > 1.0:
            fix += f", or set the USB latency timer to 1 ms (it is {self.latency_ms:g} ms)"
        raise SafetyError(f"bus budget: {self.n_servos} servos at {self.frame_rate:g} Hz need "
                          f"{self.worst_cycle_ms:.2f} ms per cycle at {self.baudrate} baud ({parts}; "
                          f"Return Delay {self.return_delay_us:g} us, USB latency {self.latency_ms:g} ms) "
                          f"but a cycle is {self.period_ms:.2f} ms; {fix}")


def read_transfer(name: str, rate_hz: float, n_servos: int, block_bytes: int) -> Transfer:
    """One SYNC_READ of a ``block_bytes`` register block from ``n_servos`` servos."""
    return Transfer(name, rate_hz, SYNC_WRITE_OVERHEAD + n_servos * SYNC_ID,
                    n_servos * (STATUS_OVERHEAD + block_bytes), n_servos)


def bus_budget(rig: RigConfig, baudrate: int | None = None, *, latency_ms: float = 1.0,
               return_delay_us: float | None = None, frame_rate: float | None = None) -> BusBudget:
    n = len(rig.servos)
    transfers = [Transfer("goal write", rig.frame_rate if frame_rate is None else frame_rate,
                          SYNC_WRITE_OVERHEAD + n * (SYNC_ID + 4), 0, 0)]
    for key, rate in {"watchdog": WATCHDOG_CHECK_HZ, **rig.bus.state_rate_hz}.items():
        size = READ_BLOCKS.get(key)
        if size is None or rate <= 0:
            continue
        transfers.append(read_transfer(f"{key} read", float(rate), n, size))
    return BusBudget(baudrate or rig.bus.baudrate, rig.frame_rate if frame_rate is None else frame_rate, n,
                     rig.bus.return_delay_us if return_delay_us is None else return_delay_us, latency_ms,
                     tuple(transfers))
