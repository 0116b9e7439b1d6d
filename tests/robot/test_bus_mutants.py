"""robot/dynamixel/bus.py under mutation (docs/results/safety_mutation.md, "Session 25: S"): the
holes its mutants showed that matter for a head, each closed here. The real SDK on the simulated
Protocol 2.0 chain in virtual time (conftest's ``sim_rig``). Docstrings name the mutants killed
("bus N": ids of the session's listing)."""

from __future__ import annotations

import pytest

from robot.dynamixel.bus import ALERT_BIT, DynamixelBus
from robot.dynamixel.tables import Reg, model_spec
from robot.errors import CommError, ServoFaultError
from tests.robot.test_stale_reply import _bus

JAW = 4          # XM430-W350
NECK_ROLL = 3


def _jaw_model(sim_rig) -> int:
    return model_spec(sim_rig.rig.servo("jaw").model).model_number


def test_ping_and_read_take_exactly_the_tries_asked(sim_rig) -> None:
    """A caller's ``retries`` (connect's PING: 1, the torque-off check's read: 1) gives that many
    more tries, no fewer, and each is counted; without, the bus's own two. Kills bus 451, 464, 530
    (ping), 467, 538 (read), 455 (the retry count), 448 (the default), 529, 537, 539."""
    bus, chain = _bus(sim_rig), sim_rig.chain
    chain.drop_replies(JAW, 1)
    assert bus.ping(JAW, retries=1) == _jaw_model(sim_rig)
    assert bus.stats.retries == 1
    chain.drop_replies(JAW, 2)
    with pytest.raises(CommError, match="after 2 tries"):
        bus.ping(JAW, retries=1)
    chain.drop_replies(JAW, 1)
    with pytest.raises(CommError, match="after 1 try"):
        bus.ping(JAW, retries=0)
    position = chain.servo(JAW).get(Reg.PRESENT_POSITION)
    chain.drop_replies(JAW, 1)
    assert bus.read(JAW, Reg.PRESENT_POSITION, retries=1) == position
    chain.drop_replies(JAW, 2)
    with pytest.raises(CommError, match="after 2 tries"):
        bus.read(JAW, Reg.PRESENT_POSITION, retries=1)
    assert bus.stats.retries == 1 + 1 + 1 + 1   # one per second try
    chain.drop_replies(JAW, 2)                   # the default: two retries (bus 448, 454)
    assert bus.read(JAW, Reg.PRESENT_POSITION) == position
    chain.drop_replies(JAW, 3)
    with pytest.raises(CommError, match="after 3 tries"):
        bus.read(JAW, Reg.PRESENT_POSITION)


@pytest.mark.parametrize("error, register, hint", [
    (4, "goal_position", "outside the servo's range"),                 # Data Range error
    (7, "max_position_limit", "EEPROM registers are locked"),          # Access, an EEPROM register
    (7, "goal_position", "Bus Watchdog fired"),                         # Access, a RAM register
    (7, None, "EEPROM registers are locked"),                          # no register known
    (1, "goal_position", None),                                        # Result Fail: no hint
])
def test_a_refused_instruction_says_what_and_why(sim_rig, error, register, hint) -> None:
    """Status-error decoding: an instruction error is a ServoFaultError of kind ``instruction``
    with the hint its code and register call for. Kills bus 64, 362, 219 (range hint), 66, 223
    (no register), 221 (no hint), 65, 361, 363."""
    bus = _bus(sim_rig)
    with pytest.raises(ServoFaultError) as e:
        bus.check_status(JAW, error, "write x", register)
    assert e.value.kind == "instruction" and e.value.servo_id == JAW
    msg = str(e.value)
    if hint is None:
        assert msg.endswith("refused: " + bus.ph.getRxPacketError(error).removeprefix("[RxPacketError] "))
    else:
        assert hint in msg
    if register is not None:   # a servo the bus has no model for: the EEPROM hint (its addresses are unknown)
        other = DynamixelBus(bus.port, {}, retries=0)
        with pytest.raises(ServoFaultError, match="EEPROM registers are locked" if error == 7 else "."):
            other.check_status(JAW, error, "write x", register)


def test_the_alert_bit_raises_the_servo_s_own_fault_and_is_counted(sim_rig) -> None:
    """A status packet with the hardware-alert bit: the first named fault of its Hardware Error
    Status (two bits: the first in the manual's order), ``hardware`` when it names none, counted
    per servo; without ``raise_alert`` counted only. A write (a goal, a torque-on) and a read raise
    it by default; a PING does not (it finds the servo, faulted or not). Kills bus 61, 213, 354,
    356, 358, 459, 594, 236, 79, 226, 465, 210, 214, 355, 357, 359, 593, 595."""
    bus, chain = _bus(sim_rig), sim_rig.chain
    with pytest.raises(ServoFaultError) as e:           # the alert bit, but no bit in the register
        bus.check_status(JAW, ALERT_BIT, "read x", "present_position")
    assert e.value.kind == "hardware" and "Hardware Error Status 0x00" in str(e.value)
    assert bus.stats.alerts[JAW] == 1
    chain.hardware_error(JAW, "overload")
    chain.hardware_error(JAW, "overheating")
    with pytest.raises(ServoFaultError) as e:
        bus.check_status(JAW, ALERT_BIT, "read x", "present_position")
    assert e.value.kind == "overheating" and "overheating, overload" in str(e.value)
    bus.check_status(JAW, ALERT_BIT, "torque off", "torque_enable", raise_alert=False)
    assert bus.stats.alerts[JAW] == 3
    with pytest.raises(ServoFaultError, match="overheating"):
        bus.write(JAW, Reg.GOAL_POSITION, 2048)
    with pytest.raises(ServoFaultError, match="overheating"):   # a read at connect finds it
        bus.read(JAW, Reg.RETURN_DELAY_TIME)
    position = chain.servo(JAW).get(Reg.PRESENT_POSITION)
    assert bus.read(JAW, Reg.PRESENT_POSITION, raise_alert=False) == position
    assert bus.ping(JAW) == _jaw_model(sim_rig)                # PING still finds the servo
    assert bus.stats.alerts[JAW] == 7


def test_a_sync_write_that_could_not_be_sent_is_an_error_not_a_frame_sent(sim_rig, monkeypatch) -> None:
    """A goal packet the port did not take (a short write: COMM_TX_FAIL) raises, and is not
    counted as sent; the next one goes out. Kills bus 104, 105, 106, 252, 253, 254, 255."""
    bus = _bus(sim_rig)
    writer = bus.sync_writer(Reg.GOAL_POSITION, [JAW, NECK_ROLL])
    monkeypatch.setattr(sim_rig.port, "writePort", lambda packet: 0)
    with pytest.raises(CommError, match="could not be sent"):
        writer.write({JAW: 2100, NECK_ROLL: 2000})
    assert writer.sent == 0
    monkeypatch.undo()
    writer.write({JAW: 2100, NECK_ROLL: 2000})
    assert writer.sent == 1
    sim_rig.chain.advance_to(sim_rig.chain.now + 0.01)
    assert sim_rig.chain.servo(JAW).get(Reg.GOAL_POSITION) == 2100


LATE_S = 0.007   # a reply late by this arrives while the bus waits for the next request's reply


def _late_reply_to_a_failed_read(sim_rig, reg: Reg) -> DynamixelBus:
    """A read of ``reg`` whose reply comes after the bus gave up on it (no retry): it arrives
    while the next request waits, a status packet of the same id and another length."""
    bus, chain = _bus(sim_rig), sim_rig.chain
    chain.servo(JAW).pos = 2300.0          # low byte 252: not the other register's value
    chain.advance_to(chain.now + 0.01)
    chain.delay_replies(JAW, LATE_S, count=1)
    with pytest.raises(CommError, match="no status packet"):
        bus.read(JAW, reg, retries=0)
    return bus


def test_a_late_reply_of_another_length_is_not_taken_for_a_read(sim_rig) -> None:
    """Replies carry no register: a late PRESENT_POSITION reply (4 data bytes) taken by a read of
    RETURN_DELAY_TIME (1 byte) was its first byte, 252. It is garbled (its length says so), and
    the read's retry gets the register. Kills bus 84, 235, 169, 380, 473."""
    bus = _late_reply_to_a_failed_read(sim_rig, Reg.PRESENT_POSITION)
    assert bus.read(JAW, Reg.RETURN_DELAY_TIME) == sim_rig.chain.servo(JAW).get(Reg.RETURN_DELAY_TIME)
    assert bus.stats.corrupt_replies == 1 and bus.stats.retries == 1


def test_a_late_reply_of_another_length_is_not_taken_for_a_group_read(sim_rig) -> None:
    """The same in a group read of the position block: the late 1-byte reply is skipped and the
    servo's own block is taken, so the gate never sees a position made of another register.
    Kills bus 290, 405."""
    bus = _late_reply_to_a_failed_read(sim_rig, Reg.RETURN_DELAY_TIME)
    reader = bus.sync_reader(Reg.PRESENT_CURRENT, Reg.PRESENT_POSITION, [JAW, NECK_ROLL])
    res = reader.read()
    assert res.missing == [] and bus.stats.corrupt_replies == 1
    assert reader.field(res, JAW, Reg.PRESENT_POSITION) == sim_rig.chain.servo(JAW).get(Reg.PRESENT_POSITION)


@pytest.mark.parametrize("latency_ms", [16.0, 0.0])
def test_a_failed_try_is_drained_for_twice_the_latency_timer(rig, latency_ms) -> None:
    """After a reply that did not come, the bus waits two USB latency timers (its late reply's
    worst delay), at least 2 ms (a pty or a native UART has no timer), and throws away what came,
    so it is not taken for the next request's answer: 32 ms at the FTDI default of 16 ms. Kills
    bus 328, 331, 332, 433."""
    from robot.simulated.chain import SimChain
    from robot.simulated.fakeport import FakePortHandler

    chain = SimChain.from_rig(rig)
    port = FakePortHandler(chain, latency_ms=latency_ms)
    port.baudrate = chain.baudrate
    assert port.openPort()
    bus = DynamixelBus(port, {s.id: model_spec(s.model) for s in rig.servos}, retries=0)
    chain.drop_replies(JAW, 1)
    t0 = chain.now
    with pytest.raises(CommError):
        bus.read(JAW, Reg.PRESENT_POSITION)
    waited_ms = (chain.now - t0) * 1000.0
    # the reply's timeout (two latency timers + 2 ms, + wire time), then the drain
    expected = 2 * latency_ms + 2.0 + max(2.0, 2 * latency_ms)
    assert expected <= waited_ms < expected + 1.0, waited_ms


def test_the_resync_after_a_retry_costs_one_read_and_knows_its_own_reply(sim_rig) -> None:
    """A retried read resynchronises with one READ of the ID register, whose reply it takes for
    its own (no stale reply counted, no drain); for a servo the bus has no model of, no resync
    (nsa servo ping --id of any id). Kills bus 333, 334, 335, 50, 196."""
    bus, chain = _bus(sim_rig), sim_rig.chain
    reads = chain.stats.packets["READ"]
    t0 = chain.now
    chain.drop_replies(JAW, 1)
    assert bus.read(JAW, Reg.PRESENT_POSITION) == chain.servo(JAW).get(Reg.PRESENT_POSITION)
    assert chain.stats.packets["READ"] - reads == 3    # the lost try, the retry, the resync
    assert bus.stats.stale_replies == 0 and bus.stats.retries == 1
    assert chain.now - t0 < 0.015     # one timeout and one drain, no second (a resync that failed)
    anonymous = DynamixelBus(sim_rig.port, {}, retries=1)
    chain.drop_replies(JAW, 1)
    assert anonymous.ping(JAW) == _jaw_model(sim_rig)


def test_a_resync_that_gets_no_reply_leaves_the_read_s_value(sim_rig) -> None:
    """The servo answers the retry, then misses the resync's READ: the read still returns what
    it got, and the next read is the servo's own answer. Kills bus 199."""
    bus, chain = _bus(sim_rig), sim_rig.chain
    ser = sim_rig.port.ser
    writes = {"n": 0}
    real_write = ser.write

    def write(data):
        writes["n"] += 1
        if writes["n"] == 3:            # the resync's READ
            chain.drop_replies(JAW, 1)
        return real_write(data)

    ser.write = write
    chain.drop_replies(JAW, 1)
    assert bus.read(JAW, Reg.PRESENT_POSITION) == chain.servo(JAW).get(Reg.PRESENT_POSITION)
    assert writes["n"] == 3 and bus.stats.timeouts[JAW] == 1
    assert bus.read(JAW, Reg.RETURN_DELAY_TIME) == chain.servo(JAW).get(Reg.RETURN_DELAY_TIME)


def test_a_port_left_busy_is_recovered_not_waited_on(sim_rig) -> None:
    """The SDK's in-use flag left set (a transfer an interrupt cut short): the read and the goal
    write free the port and go out at their second try, with no reply timeout spent; a group read
    that could not be sent frees it for the next. Kills bus 350, 82, 229, 250, 270, 20, 103, 249,
    271, 273."""
    bus, chain, port = _bus(sim_rig), sim_rig.chain, sim_rig.port
    port.is_using = True
    assert bus.read(JAW, Reg.PRESENT_POSITION) == chain.servo(JAW).get(Reg.PRESENT_POSITION)
    assert bus.stats.timeouts[JAW] == 0 and bus.stats.retries == 1
    port.is_using = True                # the SDK's PING does not free it itself
    assert bus.ping(JAW) == _jaw_model(sim_rig)
    assert bus.stats.timeouts[JAW] == 0 and bus.stats.retries == 2
    reader = bus.sync_reader(Reg.PRESENT_CURRENT, Reg.PRESENT_POSITION, [JAW, NECK_ROLL])
    port.is_using = True                # a group read not sent: every servo missing this time, not the next
    assert reader.read().missing == [JAW, NECK_ROLL]
    assert reader.read().missing == []
    writer = bus.sync_writer(Reg.GOAL_POSITION, [JAW])
    port.is_using = True
    writer.write({JAW: 2100})
    assert writer.sent == 1
    chain.advance_to(chain.now + 0.01)
    assert chain.servo(JAW).get(Reg.GOAL_POSITION) == 2100


def test_a_group_read_counts_the_reply_that_did_not_come(sim_rig) -> None:
    """A servo missing from a group read: named in the result and counted (the stats JSON's
    ``timeouts`` per id and ``missing_replies``). Kills bus 152, 154, 413, 505, 507."""
    bus, chain = _bus(sim_rig), sim_rig.chain
    reader = bus.sync_reader(Reg.PRESENT_CURRENT, Reg.PRESENT_POSITION, [JAW, NECK_ROLL])
    chain.drop_replies(JAW, 1)
    res = reader.read()
    assert res.missing == [JAW] and NECK_ROLL in res.raw
    assert bus.stats.timeouts[JAW] == 1 and bus.stats.missing_replies == 1


def test_a_group_read_of_a_block_the_servo_byte_stuffed_is_unstuffed(sim_rig, monkeypatch) -> None:
    """Protocol 2.0 stuffs FF FF FD inside a packet (FF FF FD FD): a present current of -1 and a
    velocity of -3 put that sequence in the position block, and the block read back is the
    servo's own, position included. Kills bus 489, 576."""
    bus, chain = _bus(sim_rig), sim_rig.chain
    servo = chain.servo(JAW)
    monkeypatch.setattr(servo, "_sync_present", lambda: None)   # hold the registers as set here
    servo.set(Reg.PRESENT_CURRENT, -1)
    servo.set(Reg.PRESENT_VELOCITY, -3)
    servo.set(Reg.PRESENT_POSITION, 2300)
    reader = bus.sync_reader(Reg.PRESENT_CURRENT, Reg.PRESENT_POSITION, [JAW, NECK_ROLL])
    res = reader.read()
    assert res.missing == [] and chain.stats.bytes_out > 0
    assert reader.field(res, JAW, Reg.PRESENT_CURRENT) == 0xFFFF
    assert reader.field(res, JAW, Reg.PRESENT_VELOCITY) == 0xFFFFFFFD
    assert reader.field(res, JAW, Reg.PRESENT_POSITION) == 2300


def test_ctrl_c_mid_transfer_is_raised_with_the_port_freed(sim_rig, monkeypatch) -> None:
    """Ctrl-C (or a signal's handler raising) inside a transfer reaches the caller, so the show
    stops and its safe stop can still use the port. Kills bus 321."""
    bus, port = _bus(sim_rig), sim_rig.port

    def interrupted(packet):
        raise KeyboardInterrupt

    monkeypatch.setattr(port, "writePort", interrupted)
    with pytest.raises(KeyboardInterrupt):
        bus.read(JAW, Reg.PRESENT_POSITION)
    monkeypatch.undo()
    assert not port.is_using
    assert bus.read(JAW, Reg.PRESENT_POSITION) == sim_rig.chain.servo(JAW).get(Reg.PRESENT_POSITION)


def test_a_broadcast_that_could_not_be_sent_is_an_error(sim_rig, monkeypatch) -> None:
    """The torque-off broadcast (it reaches a servo whose replies are lost) not taken by the
    port raises, so the backend does not count it as sent. Kills bus 92, 240."""
    bus = _bus(sim_rig)
    spec = model_spec(sim_rig.rig.servo("jaw").model)
    monkeypatch.setattr(sim_rig.port, "writePort", lambda packet: 0)
    with pytest.raises(CommError, match="could not be sent"):
        bus.broadcast_write(Reg.TORQUE_ENABLE, 0, spec)


def test_reboot_clears_the_hardware_error_and_an_unreadable_status_names_every_bit(sim_rig) -> None:
    """REBOOT reaches the servo and clears its Hardware Error Status; an alert whose status
    cannot be read is reported as 0xFF (every bit, the first named fault first), not a crash.
    Kills bus 93, 242, 371, 461."""
    bus, chain = _bus(sim_rig), sim_rig.chain
    chain.hardware_error(JAW, "overload")
    assert bus.hardware_error(JAW) == 0x20
    bus.reboot(JAW)
    assert chain.servo(JAW).hardware_error == 0 and bus.hardware_error(JAW) == 0
    chain.drop_replies(JAW, 3)          # the status read's three tries
    with pytest.raises(ServoFaultError) as e:
        bus.check_status(JAW, ALERT_BIT, "read x", "present_position")
    assert "Hardware Error Status 0xFF" in str(e.value) and e.value.kind == "input_voltage"


def test_a_group_read_that_ended_lets_the_port_drop_stale_input_again(sim_rig) -> None:
    """While a group read is open the port keeps what arrives (its replies); once it ended the
    port drops stale input before each request again. Kills bus 149."""
    bus = _bus(sim_rig)
    reader = bus.sync_reader(Reg.PRESENT_CURRENT, Reg.PRESENT_POSITION, [JAW, NECK_ROLL])
    reader.request()
    assert sim_rig.port.keep_input
    assert reader.collect().missing == []
    assert not sim_rig.port.keep_input and not reader.open


def test_a_servo_taken_out_of_the_group_reads_is_no_longer_asked(sim_rig, monkeypatch) -> None:
    """A servo whose replies come garbled is taken out of the group reads: the SYNC_READ no longer
    names it, so its garbled reply no longer comes between the others' (where its bytes can break
    the framing of the replies after it), and the reads no longer wait for it; once it answers PING
    again it is asked again. Session 27 listing: kills bus 445, 446 (the condition around the
    SDK's removeParam deleted, or inverted) and 447 (removeParam deleted)."""
    chain = sim_rig.chain
    asked: list[set[int]] = []
    handle = chain._handle

    def record(pkt):
        if pkt.name == "SYNC_READ":
            asked.append(set(pkt.params[4:]))
        return handle(pkt)

    monkeypatch.setattr(chain, "_handle", record)
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 10, lambda k: {})
        assert all(7 in ids for ids in asked)
        chain.corrupt_replies(7, 10_000)  # corner_l_pull: every reply fails its CRC
        sim_rig.frames(gate, 1, lambda k: {})
        n = len(asked)
        sim_rig.frames(gate, 30, lambda k: {})
        assert len(asked) > n and not any(7 in ids for ids in asked[n:]), asked[n:]
        assert all(ids == set(chain.servos) - {7} for ids in asked[n:])
        chain.faults.corrupt.clear()          # it answers again: looked for every REPROBE_S
        sim_rig.frames(gate, int(1.5 * sim_rig.rig.frame_rate), lambda k: {})
        assert 7 in asked[-1]


def test_a_bus_error_names_the_servo_and_the_stats_say_what_happened(sim_rig) -> None:
    """The error a user reads names the servo as the rig does and its id (bus 1, 92: 'servo None:'
    or no name at all), an id the rig does not name by its id alone; ``as_dict`` (the stats JSON of
    replay, live and the output process) has the counts (bus 75: None)."""
    sim_rig.port.baudrate = sim_rig.chain.baudrate
    assert sim_rig.port.openPort()
    models = {s.id: model_spec(s.model) for s in sim_rig.rig.servos}
    bus = DynamixelBus(sim_rig.port, models, names={s.id: s.name for s in sim_rig.rig.servos}, retries=1)
    sim_rig.chain.drop_replies(JAW, 2)
    with pytest.raises(CommError, match=r"^servo jaw \(id 4\): PING failed") as err:
        bus.ping(JAW)
    assert err.value.servo == "jaw"
    sim_rig.chain.drop_replies(NECK_ROLL, 2)
    with pytest.raises(CommError, match=r"^servo id 3: PING failed"):
        DynamixelBus(sim_rig.port, models, retries=1).ping(NECK_ROLL)
    stats = bus.stats.as_dict()
    assert stats["retries"] == 1 and stats["timeouts"] == {JAW: 2} and stats["corrupt"] == {}
    assert stats["transfers"] >= 1


def test_torque_off_after_a_transfer_an_interrupt_cut_short_reaches_every_servo(sim_rig) -> None:
    """Ctrl-C outside a guarded call (between the SDK's send and its read) leaves the SDK's port
    "in use": torque off frees it first (``free_port``). Without (bus 96, session 27 listing) the
    broadcast torque-off was refused as "port busy", taken for a port that failed, and no servo
    was even asked: torque stayed on all 18, "torque off: 0/18 servos confirmed"."""
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 5, lambda k: {"jaw": 0.1})
        assert all(s.torque for s in sim_rig.chain.servos.values())
        sim_rig.port.is_using = True      # what the cut-short transfer left
        gate.backend.disable_torque()
        assert gate.backend.torque_report.line() == "torque off: 18/18 servos confirmed"
        assert not any(s.torque for s in sim_rig.chain.servos.values())
