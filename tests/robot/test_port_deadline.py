"""A reply that came in time is not declared missing because the host looked late.

dynamixel_sdk's rxPacket looks for bytes, then checks the clock. A host descheduled (or paused by
its garbage collector) between an empty look and that check wakes past the deadline with the reply
in the tty: the SDK said "no status packet" (a DynamixelBackend used from Python at normal
priority, beside two CPU hogs, missed a servo's PING so). The real NsaPortHandler on a real pty;
the test plays the servo (a SimChain) and the scheduler (the clock jumps past the deadline right
after the host's empty look, while the reply arrives)."""

from __future__ import annotations

import fcntl
import os
import struct
import termios
import time
import tty

import pytest

from robot.dynamixel.bus import DynamixelBus
from robot.dynamixel.port import NsaPortHandler
from robot.dynamixel.tables import model_spec
from robot.errors import CommError
from robot.simulated.chain import SimChain

DESCHEDULED_S = 0.2   # far past a PING's ~34 ms deadline


def _waiting(fd: int) -> int:
    return struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0]


class LateHost(NsaPortHandler):
    """The port of a host that, after its first empty look for a reply, is descheduled for
    ``DESCHEDULED_S`` while the servo's reply arrives (``answer``: the servo gets the request)."""

    def __init__(self, path: str, master: int, chain: SimChain | None):
        super().__init__(path)
        self.master, self.chain = master, chain
        self.offset_s = 0.0
        self.descheduled = 0

    def getCurrentTime(self) -> float:  # noqa: N802 - SDK name
        return (time.monotonic() + self.offset_s) * 1000.0

    def readPort(self, length: int) -> bytes:  # noqa: N802 - SDK name
        out = super().readPort(length)
        if not out and not self.descheduled:
            self.descheduled += 1
            request = os.read(self.master, 4096)
            if self.chain is not None:
                for _, reply in self.chain.process(request, self.baudrate):
                    os.write(self.master, reply)
                t_end = time.monotonic() + 2.0   # the tty layer hands the bytes over (a kworker)
                while not _waiting(self.ser.fileno()) and time.monotonic() < t_end:
                    time.sleep(0.001)
            self.offset_s += DESCHEDULED_S
        return out


@pytest.fixture
def late_host(rig):
    master, slave = os.openpty()
    tty.setraw(slave)
    ports: list[LateHost] = []

    def make(chain: SimChain | None) -> tuple[DynamixelBus, LateHost]:
        port = LateHost(os.ttyname(slave), master, chain)
        port.baudrate = 1_000_000
        assert port.openPort()
        ports.append(port)
        s = rig.servo("jaw")
        return DynamixelBus(port, {s.id: model_spec(s.model)}, names={s.id: s.name}, retries=0), port

    yield make
    for p in ports:
        p.closePort()
    os.close(master)
    os.close(slave)


def test_a_reply_that_came_while_the_host_was_descheduled_is_taken(late_host, rig) -> None:
    bus, port = late_host(SimChain.from_rig(rig))
    jaw = rig.servo("jaw")
    assert bus.ping(jaw.id, retries=0) == model_spec(jaw.model).model_number   # no retry needed
    assert port.descheduled == 1 and bus.stats.timeouts[jaw.id] == 0


def test_a_reply_that_never_came_still_times_out_after_one_late_look(late_host, rig) -> None:
    bus, port = late_host(None)   # the request reaches no servo
    jaw = rig.servo("jaw")
    t0 = time.monotonic()
    with pytest.raises(CommError, match="no status packet after 1 try"):
        bus.ping(jaw.id, retries=0)
    assert time.monotonic() - t0 < 1.0 and bus.stats.timeouts[jaw.id] == 1
