"""Replies that come late for a moment are not a bus that went down (tests/robot/test_cli.py's CI
flake, docs/results/safety_mutation.md "Session 26: S"). Between the servos and nsa sits the host's
tty layer: a USB adapter's received bytes, like a pty's, are handed to readers by a
normal-priority kernel worker, which a loaded host delays (25-45 ms measured on the pty beside two
CPU hogs, docs/results/latency.md). Two group reads in a row whose replies all came after their
timeout were declared a bus-wide failure: the show stopped and the safe state was applied,
while every servo had answered. The real SDK on the simulated chain in virtual time (conftest's
``sim_rig``); the chain's replies are delayed as a busy host delivers them."""

from __future__ import annotations

import pytest

from robot.dynamixel.backend import BUS_DOWN_S

FIRST = 1   # the first id of every group read: its reply late makes every reply after it late


def _late_for(sim_rig, gate, late_s: float, reads: int) -> None:
    """The next ``reads`` group reads' replies all arrive ``late_s`` after the servos sent them."""
    sim_rig.chain.delay_replies(FIRST, late_s, count=reads)


@pytest.mark.parametrize("late_ms, reads", [(40, 2), (40, 4), (100, 2)])
def test_replies_late_for_a_moment_do_not_stop_the_show(sim_rig, late_ms, reads) -> None:
    """Two (or four) reads whose every reply came 40 ms late, two 100 ms late: on HEAD the second
    was "bus-wide failure ... no servo answers" and the gate latched it. The show goes on, and
    every servo's state is read again once the replies are on time."""
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 10)
        be = gate.backend
        missing0 = be.bus.stats.missing_replies
        _late_for(sim_rig, gate, late_ms / 1000.0, reads)
        sim_rig.frames(gate, reads + 10)
        assert be.bus.stats.missing_replies - missing0 >= 18 * reads   # they did come late
        assert gate.fault is None and gate.mode == "running", gate.fault
        assert not be.absent and set(be.read_state()) == set(sim_rig.rig.servo_names)


def test_a_bus_that_stays_silent_is_still_a_bus_wide_failure_within_bus_down_s(sim_rig) -> None:
    """The other side of the rule: every servo silent for good is a fault no later than
    BUS_DOWN_S after the last reply, plus one read (and not before BUS_DOWN_S)."""
    gate = sim_rig.gate()
    with gate:
        sim_rig.frames(gate, 10)
        t0 = sim_rig.chain.now
        for i in sim_rig.chain.servos:
            sim_rig.chain.vanish(i)
        period = 1.0 / sim_rig.rig.frame_rate
        sim_rig.frames(gate, int(BUS_DOWN_S / period) + 4)
        assert gate.mode == "fault" and gate.fault.servo is None and gate.fault.kind == "comm"
        assert "bus-wide failure" in gate.fault.message and "no servo answers" in gate.fault.message
        assert BUS_DOWN_S <= gate.fault.time - t0 <= BUS_DOWN_S + 2 * period


def test_late_replies_do_not_stop_the_deadline_loop_on_a_pty_s_timeouts(rig) -> None:
    """The same on ``nsa live``'s path (the output process's deadline loop, reads cut at the next
    goal write and finished later) with a pty's 16 ms latency margin (34 ms per missing reply):
    the latency bench's "+2 hogs" run stopped on this (docs/results/latency.json, after_live2)."""
    from tests.robot.test_read_deadline import Rig

    r = Rig(rig)
    with r:
        r.run(0.3)
        r.chain.delay_replies(FIRST, 0.045, count=2)
        r.run(0.6)
        assert r.gate.fault is None, r.gate.fault
        assert not r.backend.absent   # none declared gone: the ones a cut read missed answer PING
        r.run(0.8)                    # and rejoin the reads, one PING per frame with time for it
        assert set(r.backend.read_state()) == set(rig.servo_names)
