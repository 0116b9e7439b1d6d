"""The in-process fake serial port: the real dynamixel_sdk talks to a SimChain through it.

:class:`FakePortHandler` is a PortHandler subclass whose ``ser`` is a :class:`FakeSerial`, so
nothing in the SDK is monkeypatched. Time is the chain's virtual clock: bytes become readable
when their last bit would have arrived at the baud, and a wait for a reply that never comes
jumps the clock to the SDK's timeout instead of spinning through it.
"""

from __future__ import annotations

from collections import deque

from robot.dynamixel.port import NsaPortHandler
from robot.simulated.chain import SimChain


class FakeSerial:
    """The part of pyserial's Serial that dynamixel_sdk uses."""

    def __init__(self, chain: SimChain, baudrate: int, latency_ms: float = 0.0):
        self.chain = chain
        self.baudrate = baudrate
        self.latency_s = latency_ms / 1000.0
        self.is_open = True
        self.fail_writes = 0  # fault injection: the next writes raise, as from a pulled USB cable
        self._rx: deque[tuple[float, bytes]] = deque()
        self._partial = b""

    def write(self, data: bytes | list[int]) -> int:
        if not self.is_open:
            raise OSError("fake serial port is closed")
        if self.fail_writes > 0:
            self.fail_writes -= 1
            raise OSError(5, "Input/output error (injected: device disconnected)")
        payload = bytes(data)
        for t, reply in self.chain.process(payload, self.baudrate):
            self._rx.append((t + self.latency_s, reply))
        # the host's write blocks for as long as the bytes take on the wire
        self.chain.advance_to(self.chain.now + self.chain.wire_time(len(payload)))
        return len(payload)

    def _take_arrived(self) -> None:
        while self._rx and self._rx[0][0] <= self.chain.now + 1e-12:
            self._partial += self._rx.popleft()[1]

    def read(self, size: int = 1) -> bytes:
        self._take_arrived()
        out, self._partial = self._partial[:size], self._partial[size:]
        return out

    @property
    def in_waiting(self) -> int:
        self._take_arrived()
        return len(self._partial)

    def next_arrival(self) -> float | None:
        return self._rx[0][0] if self._rx else None

    def reset_input_buffer(self) -> None:
        self._take_arrived()
        self._partial = b""

    def close(self) -> None:
        self.is_open = False


class FakePortHandler(NsaPortHandler):
    """A PortHandler on a SimChain in this process (virtual time)."""

    def __init__(self, chain: SimChain, port_name: str = "sim://chain", latency_ms: float = 0.0):
        super().__init__(port_name, latency_ms=latency_ms)
        self.chain = chain

    is_open: bool
    ser: FakeSerial

    def setupPort(self, cflag_baud: int) -> bool:  # noqa: N802 - SDK name
        if self.is_open:
            self.closePort()
        self.ser = FakeSerial(self.chain, self.baudrate, self.latency_ms)
        self.is_open = True
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        return True

    def getCurrentTime(self) -> float:  # noqa: N802 - SDK name
        return self.chain.now * 1000.0

    def readPort(self, length: int) -> bytes:  # noqa: N802 - SDK name
        if self._unread:
            return self._take_unread(length)
        data = self.ser.read(length)
        if data:
            return data
        # nothing has arrived yet: let virtual time pass to the next byte or past the timeout
        deadline = (self.packet_start_time + self.packet_timeout) / 1000.0 + 1e-6
        nxt = self.ser.next_arrival()
        self.chain.advance_to(deadline if nxt is None else min(nxt, deadline))
        return self.ser.read(length)
