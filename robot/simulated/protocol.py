"""Dynamixel Protocol 2.0 packets, written from the protocol description (not from the SDK), so
that the SDK is tested against an independent implementation: header FF FF FD 00, id, length,
instruction, parameters, CRC-16 (polynomial 0x8005, no reflection, initial value 0) and byte
stuffing (FF FF FD -> FF FF FD FD inside the instruction and parameters)."""

from __future__ import annotations

from dataclasses import dataclass

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE

PING, READ, WRITE, REG_WRITE, ACTION, FACTORY_RESET, REBOOT = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x08
STATUS, SYNC_READ, SYNC_WRITE, BULK_READ, BULK_WRITE = 0x55, 0x82, 0x83, 0x92, 0x93
INSTRUCTION_NAMES = {PING: "PING", READ: "READ", WRITE: "WRITE", REG_WRITE: "REG_WRITE", ACTION: "ACTION",
                     FACTORY_RESET: "FACTORY_RESET", REBOOT: "REBOOT", STATUS: "STATUS",
                     SYNC_READ: "SYNC_READ", SYNC_WRITE: "SYNC_WRITE", BULK_READ: "BULK_READ",
                     BULK_WRITE: "BULK_WRITE"}

# status error byte
ERR_RESULT_FAIL, ERR_INSTRUCTION, ERR_CRC, ERR_DATA_RANGE, ERR_DATA_LENGTH, ERR_DATA_LIMIT, ERR_ACCESS = range(1, 8)
ERR_ALERT = 0x80


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_TABLE = _crc_table()


def crc16(data: bytes | bytearray) -> int:
    crc = 0
    for b in data:
        crc = ((crc << 8) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Stuff instruction+parameters (the bytes after the length field)."""
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and out[-3:-1] == b"\xff\xff":
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if body[i] == 0xFD and out[-3:-1] == b"\xff\xff" and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1  # drop the stuffed byte
        i += 1
    return bytes(out)


def build_packet(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    body = stuff(bytes([instruction]) + bytes(params))
    head = HEADER + bytes([dxl_id]) + (len(body) + 2).to_bytes(2, "little")
    packet = head + body
    return packet + crc16(packet).to_bytes(2, "little")


def build_status(dxl_id: int, error: int, params: bytes = b"", *, corrupt: bool = False) -> bytes:
    pkt = bytearray(build_packet(dxl_id, STATUS, bytes([error]) + bytes(params)))
    if corrupt:
        pkt[-1] ^= 0x5A
    return bytes(pkt)


@dataclass(frozen=True)
class Packet:
    id: int
    instruction: int
    params: bytes
    crc_ok: bool = True
    size: int = 0  # bytes on the wire

    @property
    def name(self) -> str:
        return INSTRUCTION_NAMES.get(self.instruction, f"0x{self.instruction:02X}")


class PacketParser:
    """Incremental parser: feed bytes as they arrive, get whole packets (CRC-checked) out."""

    MAX_LENGTH = 1024

    def __init__(self) -> None:
        self.buf = bytearray()
        self.discarded = 0

    def feed(self, data: bytes) -> list[Packet]:
        self.buf += data
        out: list[Packet] = []
        while True:
            start = self.buf.find(HEADER)
            if start < 0:
                keep = 3  # a header may be split across reads
                self.discarded += max(0, len(self.buf) - keep)
                del self.buf[:max(0, len(self.buf) - keep)]
                return out
            if start:
                self.discarded += start
                del self.buf[:start]
            if len(self.buf) < 7:
                return out
            length = int.from_bytes(self.buf[5:7], "little")
            if length < 3 or length > self.MAX_LENGTH:
                self.discarded += 1
                del self.buf[:1]
                continue
            total = 7 + length
            if len(self.buf) < total:
                return out
            raw = bytes(self.buf[:total])
            del self.buf[:total]
            ok = crc16(raw[:-2]) == int.from_bytes(raw[-2:], "little")
            body = unstuff(raw[7:-2])
            out.append(Packet(raw[4], body[0] if body else 0, body[1:], ok, total))
