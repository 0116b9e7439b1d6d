"""The byte-level fake: our Protocol 2.0 codec against the SDK's, and the simulated chain with
the real dynamixel_sdk as its client (through the in-process fake port)."""

from __future__ import annotations

import pytest
from dynamixel_sdk import COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler
from hypothesis import given, settings
from hypothesis import strategies as st

from robot.dynamixel.tables import MODELS, Reg
from robot.simulated.chain import SimChain
from robot.simulated.fakeport import FakePortHandler
from robot.simulated.protocol import (PacketParser, build_packet, build_status, crc16, stuff, unstuff, WRITE,
                                    ERR_ACCESS)
from robot.simulated.servo import SimServo

PH = PacketHandler(2.0)


@given(st.binary(max_size=64))
@settings(derandomize=True, max_examples=100, deadline=None)
def test_crc_matches_the_sdk(data: bytes) -> None:
    assert crc16(data) == PH.updateCRC(0, list(data), len(data))


def test_crc_reference_value() -> None:
    # the PING example of the ROBOTIS e-Manual: FF FF FD 00 01 03 00 01 -> CRC 19 4E
    assert crc16(bytes.fromhex("FFFFFD0001030001")) == 0x4E19


@given(st.lists(st.sampled_from([0xFF, 0xFD, 0x00, 0x01]), max_size=40))
@settings(derandomize=True, max_examples=150, deadline=None)
def test_stuffing_round_trips_and_matches_the_sdk(body: list[int]) -> None:
    raw = bytes(body)
    assert unstuff(stuff(raw)) == raw
    assert b"\xff\xff\xfd" not in stuff(raw).replace(b"\xff\xff\xfd\xfd", b"")
    # the SDK's own stuffing of the same instruction packet gives the same bytes on the wire
    pkt = [0xFF, 0xFF, 0xFD, 0x00, 0x05, 0, 0, WRITE, *raw, 0, 0]
    n = len(raw) + 3
    pkt[5], pkt[6] = n & 0xFF, n >> 8
    sdk = PH.addStuffing(pkt)
    total = sdk[5] | (sdk[6] << 8)
    crc = PH.updateCRC(0, sdk, total + 7 - 2)
    sdk[total + 5], sdk[total + 6] = crc & 0xFF, crc >> 8
    assert bytes(sdk[:total + 7]) == build_packet(5, WRITE, raw)


def test_parser_reassembles_split_and_noisy_input() -> None:
    p = PacketParser()
    a = build_packet(3, WRITE, bytes([116, 0, 0xFF, 0xFF, 0xFD, 0x00]))
    b = build_status(7, 0, b"\x01\x02")
    stream = b"\x00\x13" + a + b
    out = []
    for i in range(0, len(stream), 5):
        out += p.feed(stream[i:i + 5])
    assert [(x.id, x.instruction, x.crc_ok) for x in out] == [(3, WRITE, True), (7, 0x55, True)]
    assert out[0].params == bytes([116, 0, 0xFF, 0xFF, 0xFD, 0x00])
    bad = bytearray(a)
    bad[-1] ^= 1
    assert p.feed(bytes(bad))[0].crc_ok is False


@pytest.fixture
def chain_port():
    servos = [SimServo(1, MODELS["XM430-W350"]), SimServo(2, MODELS["XL330-M288"]),
              SimServo(3, MODELS["XL430-W250"], return_delay_us=500)]
    chain = SimChain(servos, baudrate=1_000_000)
    port = FakePortHandler(chain)
    assert port.openPort()
    return chain, port


def test_sdk_ping_read_write_and_eeprom_lock(chain_port) -> None:
    chain, port = chain_port
    model, result, error = PH.ping(port, 2)
    assert (model, result, error) == (1200, COMM_SUCCESS, 0)
    assert PH.ping(port, 9)[1] == COMM_RX_TIMEOUT
    data, result = PH.broadcastPing(port)
    assert result == COMM_SUCCESS and {i: v[0] for i, v in data.items()} == {1: 1020, 2: 1200, 3: 1060}
    # EEPROM (Return Delay Time) is writable with torque off, locked with torque on
    assert PH.write1ByteTxRx(port, 1, 9, 10) == (COMM_SUCCESS, 0)
    assert PH.read1ByteTxRx(port, 1, 9) == (10, COMM_SUCCESS, 0)
    assert PH.write1ByteTxRx(port, 1, 64, 1) == (COMM_SUCCESS, 0)
    assert PH.write1ByteTxRx(port, 1, 9, 0) == (COMM_SUCCESS, ERR_ACCESS)
    assert PH.read1ByteTxRx(port, 1, 9)[0] == 10
    # read-only registers refuse a write
    assert PH.write4ByteTxRx(port, 1, 132, 0)[1] == ERR_ACCESS


def test_sync_write_moves_servos_at_their_speed_and_sync_read_reports_them(chain_port) -> None:
    chain, port = chain_port
    for i in (1, 2, 3):
        assert PH.write1ByteTxRx(port, i, 64, 1) == (COMM_SUCCESS, 0)
    gsw = GroupSyncWrite(port, PH, 116, 4)
    for i in (1, 2, 3):
        gsw.addParam(i, list((2048 + 1000).to_bytes(4, "little")))
    assert gsw.txPacket() == COMM_SUCCESS
    t0 = chain.now
    chain.advance_to(t0 + 0.1)
    gsr = GroupSyncRead(port, PH, 132, 4)
    for i in (1, 2, 3):
        gsr.addParam(i)
    assert gsr.txRxPacket() == COMM_SUCCESS
    moved = {i: gsr.getData(i, 132, 4) - 2048 for i in (1, 2, 3)}
    for i, spec in ((1, MODELS["XM430-W350"]), (2, MODELS["XL330-M288"]), (3, MODELS["XL430-W250"])):
        bound = spec.no_load_speed * spec.ticks_per_rad * (chain.now - t0) + 1
        assert 0 < moved[i] <= bound  # moving, never faster than the motor can
    assert moved[2] > moved[1]  # the XL330 is the fastest of the three
    chain.advance_to(chain.now + 2.0)
    assert gsr.txRxPacket() == COMM_SUCCESS
    assert all(gsr.getData(i, 132, 4) == 3048 for i in (1, 2, 3))


def test_wire_time_is_accounted_at_the_baud(chain_port) -> None:
    chain, port = chain_port
    t0, w0 = chain.now, chain.stats.wire_time_s
    data, result, _ = PH.readTxRx(port, 3, 132, 4)
    assert result == COMM_SUCCESS
    # 14-byte READ + 15-byte status at 10 bits/byte, plus servo 3's 500 us Return Delay Time
    expected = (14 + 15) * 10 / 1_000_000 + 500e-6
    assert chain.stats.wire_time_s - w0 == pytest.approx(expected, rel=1e-9)
    assert chain.now - t0 >= expected - 1e-9


def test_current_and_temperature_rise_with_load_until_overheating_shuts_down(chain_port) -> None:
    chain, port = chain_port
    PH.write1ByteTxRx(port, 1, 64, 1)
    chain.advance_to(chain.now + 0.1)
    light = PH.read2ByteTxRx(port, 1, 126)[0]
    chain.servo(1).load = 0.6
    chain.advance_to(chain.now + 0.1)
    loaded = PH.read2ByteTxRx(port, 1, 126)[0]
    assert loaded * MODELS["XM430-W350"].current_unit_a > 0.5 > light * MODELS["XM430-W350"].current_unit_a
    temps = []
    while PH.read1ByteTxRx(port, 1, 64)[0] and len(temps) < 100:
        chain.advance_to(chain.now + 5.0)
        temps.append(PH.read1ByteTxRx(port, 1, 146)[0])
    assert temps == sorted(temps) and temps[-1] >= 80 > temps[0]  # the XM430's limit
    value, result, error = PH.read1ByteTxRx(port, 1, 70)
    assert value == 0x04 and error & 0x80  # overheating, and torque went off by itself


def test_faults_dropped_corrupt_hardware_vanish_and_reboot(chain_port) -> None:
    chain, port = chain_port
    chain.drop_replies(1)
    assert PH.ping(port, 1)[1] == COMM_RX_TIMEOUT
    assert PH.ping(port, 1)[1] == COMM_SUCCESS
    chain.corrupt_replies(2)
    assert PH.ping(port, 2)[1] == COMM_RX_CORRUPT
    PH.write1ByteTxRx(port, 2, 64, 1)
    chain.hardware_error(2, "overload")
    value, result, error = PH.read1ByteTxRx(port, 2, 70)
    assert result == COMM_SUCCESS and error & 0x80 and value == 0x20
    assert PH.read1ByteTxRx(port, 2, 64)[0] == 0  # shut down by itself
    assert PH.write1ByteTxRx(port, 2, 64, 1)[1] & 0x7F  # refuses torque until rebooted
    assert PH.reboot(port, 2) == (COMM_SUCCESS, 0x80)
    assert PH.read1ByteTxRx(port, 2, 70) == (0, COMM_SUCCESS, 0)
    chain.vanish(3, at=chain.now + 0.5)
    assert PH.ping(port, 3)[1] == COMM_SUCCESS
    chain.advance_to(chain.now + 1.0)
    assert PH.ping(port, 3)[1] == COMM_RX_TIMEOUT


def test_a_lost_write_status_does_the_write_and_withholds_only_its_reply(chain_port) -> None:
    """``lose_write_status``: the named servo carries out every WRITE of the value to the register
    (torque goes on) and sends no status packet for it; a read of the register, a write of another
    value, another register and another servo all answer."""
    chain, port = chain_port
    torque = MODELS["XL330-M288"].addr(Reg.TORQUE_ENABLE)[0]
    chain.lose_write_status(2, Reg.TORQUE_ENABLE, 1)
    for _ in range(2):
        assert PH.write1ByteTxRx(port, 2, torque, 1)[0] == COMM_RX_TIMEOUT
        assert chain.servo(2).get(Reg.TORQUE_ENABLE) == 1              # it did switch on
    assert chain.faults.lost_status[2] == 2
    assert PH.read1ByteTxRx(port, 2, torque) == (1, COMM_SUCCESS, 0)
    assert PH.write1ByteTxRx(port, 2, torque, 0) == (COMM_SUCCESS, 0)
    assert PH.write1ByteTxRx(port, 2, MODELS["XL330-M288"].addr(Reg.LED)[0], 1) == (COMM_SUCCESS, 0)
    assert PH.write1ByteTxRx(port, 1, MODELS["XM430-W350"].addr(Reg.TORQUE_ENABLE)[0], 1) == (COMM_SUCCESS, 0)
    assert chain.faults.lost_status == {2: 2} and chain.stats.dropped == 0
    chain.lose_write_status(3, Reg.TORQUE_ENABLE)                        # any value
    assert PH.write1ByteTxRx(port, 3, MODELS["XL430-W250"].addr(Reg.TORQUE_ENABLE)[0], 0)[0] == COMM_RX_TIMEOUT
    assert chain.faults.lost_status[3] == 1


def test_reads_are_counted_by_register(chain_port) -> None:
    """``stats.reads``: each READ packet by (address, length), so a test can say which register a
    read was (the bus's resynchronising read is 3 bytes from the ID register)."""
    chain, port = chain_port
    PH.read1ByteTxRx(port, 1, 7)
    PH.readTxRx(port, 2, 7, 3)
    PH.readTxRx(port, 2, 7, 3)
    PH.read4ByteTxRx(port, 3, 132)
    PH.ping(port, 1)
    assert chain.stats.reads == {(7, 1): 1, (7, 3): 2, (132, 4): 1}
    assert chain.stats.packets["READ"] == 4


def test_a_missing_reply_costs_virtual_time_not_cpu(chain_port) -> None:
    chain, port = chain_port
    port.latency_ms = 16.0  # the SDK's own assumption
    t0 = chain.now
    assert PH.ping(port, 42)[1] == COMM_RX_TIMEOUT
    waited_ms = (chain.now - t0) * 1000
    assert 34.0 <= waited_ms <= 35.0  # tx time + 2 x 16 ms + 2 ms, as the SDK computes it


def test_a_crc_error_in_an_instruction_gets_a_crc_error_status(chain_port) -> None:
    chain, port = chain_port
    pkt = bytearray(build_packet(1, 0x01))
    pkt[-1] ^= 0xFF
    replies = chain.process(bytes(pkt), 1_000_000)
    assert replies and PacketParser().feed(replies[0][1])[0].params[0] == 3  # ERR_CRC


def test_a_host_at_the_wrong_baud_gets_no_answer(chain_port) -> None:
    chain, port = chain_port
    assert port.setBaudRate(57600)
    assert PH.ping(port, 1)[1] == COMM_RX_TIMEOUT
    assert chain.stats.baud_mismatch_bytes > 0


def test_from_rig_matches_ids_models_and_neutral(rig) -> None:
    chain = SimChain.from_rig(rig)
    assert sorted(chain.servos) == sorted(s.id for s in rig.servos)
    for s in rig.servos:
        assert chain.servo(s.id).get(Reg.MODEL_NUMBER) == MODELS[s.model].model_number
