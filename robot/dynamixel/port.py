"""dynamixel_sdk's PortHandler with three of its traps fixed, for real serial ports.

The SDK (4.1.0) opens pyserial with ``timeout=0`` and waits for a status packet by calling
``readPort`` in a loop until ``packet_timeout`` passes: a missing reply busy-polls a core for
``tx time + 2*LATENCY_TIMER + 2`` ms, with LATENCY_TIMER fixed at 16 ms (~34 ms per missing
reply). Its clock is ``time.time()``, so a wall-clock step (NTP) stretches or cuts a timeout.
And an exception inside a transfer leaves ``is_using`` True, after which every call answers
"port busy". And before every packet it sends, it flushes the input with ``tcflush``.

Linux's tty layer hands received bytes to readers in a normal-priority kworker (the flip
buffer's flush work). ``tcflush`` waits for that worker to let go of the buffer, and so do
``select``/``poll`` and ``read`` on a tty with no input ready: they wait for the queued flush
work to finish (``tty_buffer_flush_work``). Under load the worker waits its turn behind every
normal process, so a real-time reader was held 25-120 ms (docs/results/latency.md). Here: the
timeout uses the port's real USB latency timer, the clock is monotonic, and the port is only
read when the tty says bytes are there (``FIONREAD``), sleeping ``POLL_S`` between looks, so
neither waiting nor :meth:`clearPort` (which drops what has arrived by reading it) ever waits
for the worker; :meth:`recover` clears the in-use flag (and does flush).

And the SDK declares a reply missing when its check of the clock, made after a look that found
nothing, says the deadline has passed: a host descheduled (or paused by its garbage collector)
between that look and the check wakes past the deadline with the reply waiting in the tty, and
drops it. Here a timeout needs one look made after the deadline (:meth:`isPacketTimeout`).
"""

from __future__ import annotations

import fcntl
import os
import struct
import termios
import time
from collections.abc import Callable
from typing import Any, TypeVar

from dynamixel_sdk import PortHandler

from robot.dynamixel.tables import HOST_BAUD_RATES
from robot.errors import CommError

T = TypeVar("T")
DEFAULT_LATENCY_MS = 16.0
POLL_S = 0.0005   # between looks for bytes while a reply is awaited  # the FTDI default, and what the SDK assumes


class NsaPortHandler(PortHandler):
    def __init__(self, port_name: str, latency_ms: float = DEFAULT_LATENCY_MS):
        super().__init__(port_name)
        self.latency_ms = float(latency_ms)
        # a group read left open over a tick (robot.dynamixel.bus.SyncReader.collect): what
        # arrives is its replies, kept across the goal write in between
        self.keep_input = False
        self._unread = b""
        # the longest single read or write call into the serial port since the backend last
        # reset it (a call that blocks in the kernel's tty layer, not a wait for bytes)
        self.io_max_s = 0.0
        self.wait_s = 0.0   # time spent waiting for bytes (select) since the same reset
        self._looked_late = False   # a look for the reply was made since its deadline passed
        # a reply is waited for at least this long (ms): the backend's patient PING at connect
        self.min_timeout_ms = 0.0

    def setupPort(self, cflag_baud: int) -> bool:  # noqa: N802 - SDK name
        """The SDK's, then an exclusive lock on the port: a second program on the bus (nsa servo
        scan during a replay) read the other's replies as garbage ("unknown model 120") and made
        it declare a servo that was there gone from the bus."""
        ok = bool(super().setupPort(cflag_baud))
        if not ok:
            return ok
        try:
            fcntl.flock(self.ser.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            self.ser.close()
            self.is_open = False
            raise CommError(f"{self.port_name} is in use by another program (an nsa replay, live or servo "
                            f"command, a serial terminal): stop it first") from e
        return ok

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 - SDK name
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = max(self.tx_time_per_byte * packet_length + 2.0 * self.latency_ms + 2.0,
                                  self.min_timeout_ms)
        self._looked_late = False

    def setPacketTimeoutMillis(self, msec: float) -> None:  # noqa: N802 - SDK name
        super().setPacketTimeoutMillis(msec)
        self._looked_late = False

    def isPacketTimeout(self) -> bool:  # noqa: N802 - SDK name
        """The SDK's check, made after a look for the reply found it incomplete: past the
        deadline, the first check asks for one more look (the last one may have been made before
        the deadline by a host that was then descheduled: a reply that came in time is in the
        tty); the next says timed out. One look, so bytes that keep coming cannot hold a read open."""
        if self.remaining_ms() >= 0.0:
            return False
        if not self._looked_late:
            self._looked_late = True
            return False
        self.packet_timeout = 0
        return True

    def getCurrentTime(self) -> float:  # noqa: N802 - SDK name
        return time.monotonic() * 1000.0

    def clearPort(self) -> None:  # noqa: N802 - SDK name
        """Drop what has arrived (stale replies) without waiting for the tty layer; nothing
        while a group read is open (its replies are coming)."""
        if self.ser is None or self.keep_input:
            return
        self._unread = b""
        while self._read_ready(4096):
            pass

    def _read_ready(self, length: int) -> bytes:
        """What has arrived (up to ``length`` bytes), read only if the tty says it is there."""
        try:
            fd = self.ser.fileno()
        except (AttributeError, OSError, ValueError):   # not a tty (a fake serial)
            return self.ser.read(length)
        ready = struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]
        return os.read(fd, min(ready, length)) if ready > 0 else b""

    def unread(self, data: list[int] | bytes) -> None:
        """Give back the start of a reply that a read's budget cut off: the next read gets it
        first, followed by the rest as it arrives."""
        self._unread = bytes(data) + self._unread

    def _take_unread(self, length: int) -> bytes:
        out, self._unread = self._unread[:length], self._unread[length:]
        return out

    def remaining_ms(self) -> float:
        return self.packet_timeout - (self.getCurrentTime() - self.packet_start_time)

    def readPort(self, length: int) -> bytes:  # noqa: N802 - SDK name
        if self._unread:
            return self._take_unread(length)
        data = self._timed(self._read_ready, length)
        if data:
            return data
        wait = min(self.remaining_ms() / 1000.0, POLL_S)
        if wait > 0:
            t0 = time.monotonic()
            time.sleep(wait)
            self.wait_s += time.monotonic() - t0
        return self._timed(self._read_ready, length)

    def writePort(self, packet: list[int]) -> int:  # noqa: N802 - SDK name
        return self._timed(super().writePort, packet)

    def _timed(self, call: Callable[[Any], T], arg: Any) -> T:
        t0 = time.monotonic()
        out = call(arg)
        self.io_max_s = max(self.io_max_s, time.monotonic() - t0)
        return out

    def recover(self) -> None:
        """Clear the SDK's in-use flag and stale input after a failed transfer."""
        self.is_using = False
        self.keep_input = False
        self._unread = b""
        if self.is_open and self.ser is not None:
            try:
                self.ser.reset_input_buffer()
            except Exception:  # noqa: BLE001 - the port may be gone; the next call will say so
                pass


def open_port(port: Any, name: str) -> None:
    """Open ``port`` (a PortHandler) at its ``baudrate``, or raise one CommError that says why.
    The SDK's ``openPort`` returns False, leaving no serial object behind, for a rate it cannot
    set (4.5 Mbps, which the servos have, is one)."""
    try:
        ok = port.openPort()
    except CommError:  # already says what is wrong (NsaPortHandler: the port is in use)
        raise
    except Exception as e:  # noqa: BLE001 - pyserial: missing device, permissions, busy
        hint = " (add yourself to the dialout group, then log in again)" if "ermission" in str(e) else \
            " (list the serial ports with: nsa devices)"
        raise CommError(f"cannot open serial port {name}: {e}{hint}") from e
    if not ok:
        raise CommError(f"{name}: baud rate {port.baudrate} is not one dynamixel_sdk supports; "
                        f"use one of {', '.join(str(b) for b in HOST_BAUD_RATES)}")
