"""Fuzz targets for the robot loaders (registered in bench/bench_fuzz.py, run by it and by
tests/robot/test_fuzz.py): each takes bytes and either returns or raises one of ``DOCUMENTED``;
anything else is a bug. The status-packet target feeds the bytes, as the reply on the wire, to the real SDK and to
this package's reads (one READ, one SYNC_READ) through the in-process fake port."""

from __future__ import annotations

import json
import tempfile
from collections.abc import Callable
from pathlib import Path

from robot.config import load_rig
from robot.dynamixel.bus import DynamixelBus
from robot.dynamixel.calibration import load_calibration
from robot.dynamixel.tables import MODELS, Reg
from robot.errors import CommError, RigConfigError, ServoFaultError
from robot.simulated.chain import SimChain
from robot.simulated.fakeport import FakePortHandler, FakeSerial
from robot.simulated.protocol import build_status

DOCUMENTED = (CommError, ServoFaultError, RigConfigError)


class _ReplySerial(FakeSerial):
    """Answers every write with the given bytes (then nothing)."""

    def __init__(self, chain: SimChain, baudrate: int, reply: bytes):
        super().__init__(chain, baudrate)
        self.reply = reply

    def write(self, data: bytes | list[int]) -> int:
        self.chain.advance_to(self.chain.now + self.chain.wire_time(len(bytes(data))))
        if self.reply:
            self._rx.append((self.chain.now, self.reply))
            self.reply = b""
        return len(bytes(data))


def valid_status() -> bytes:
    """A well-formed status packet answering a 4-byte read of id 1 (present position 2048)."""
    return build_status(1, 0, (2048).to_bytes(4, "little"))


def status_packet(reply: bytes) -> None:
    chain = SimChain([])
    port = FakePortHandler(chain)
    port.openPort()
    port.ser = _ReplySerial(chain, port.baudrate, reply)
    bus = DynamixelBus(port, {1: MODELS["XL330-M288"], 2: MODELS["XL330-M288"]}, retries=0)
    # a group read reports what did not come (it raises only for the port); a READ raises
    bus.sync_reader(Reg.PRESENT_POSITION, Reg.PRESENT_POSITION, [1, 2]).read()
    port.ser = _ReplySerial(chain, port.baudrate, reply)
    bus.read(1, Reg.PRESENT_POSITION)


def _load(text: bytes, name: str, loader: Callable[[Path], object]) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / name
        path.write_bytes(text)
        loader(path)


def rig_toml(text: bytes) -> None:
    _load(text, "rig.toml", load_rig)


def calibration_json(text: bytes) -> None:
    rig = load_rig()
    _load(text, "rig.calibration.json", lambda p: load_calibration(p, rig))


def valid_calibration() -> bytes:
    rig = load_rig()
    return json.dumps({"format": 1, "baudrate": 1000000, "recorded": "2026-01-01T00:00:00Z",
                       "servos": {s.name: {"id": s.id, "neutral_tick": 2048, "min_tick": 1500, "max_tick": 2600}
                                  for s in rig.servos}}).encode()
