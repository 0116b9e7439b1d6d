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


@pytest.mark.parametrize("late_ms", [60, 100])
def test_late_replies_do_not_stop_the_deadline_loop_on_a_pty_s_timeouts(rig, late_ms) -> None:
    """The same on ``nsa live``'s path (the output process's deadline loop, reads cut at the next
    goal write and finished later) with a pty's 16 ms latency margin (34 ms per missing reply):
    the latency bench's "+2 hogs" run stopped on this (docs/results/latency.json, after_live2).
    60 ms, not the 45 ms measured on the pty: in this loop 45 ms late leaves the next read with
    7 of 18 missing (not all), so the old rule (two all-missing reads) never fired and the test
    passed without the fix; 60 and 100 ms (under latency.md's 117 ms stall) give two
    all-missing reads in a row, which the old rule declared a bus-wide failure."""
    from tests.robot.test_read_deadline import Rig

    r = Rig(rig)
    with r:
        r.run(0.3)
        missing0 = r.backend.bus.stats.missing_replies
        r.chain.delay_replies(FIRST, late_ms / 1000.0, count=2)
        r.run(0.6)
        assert r.backend.bus.stats.missing_replies - missing0 >= 2 * 18   # two reads got no reply in time
        assert r.gate.fault is None, r.gate.fault
        assert not r.backend.absent   # none declared gone: the ones a cut read missed answer PING
        r.run(0.8)                    # and rejoin the reads, one PING per frame with time for it
        assert set(r.backend.read_state()) == set(rig.servo_names)


def test_until_bus_down_s_the_servos_that_still_hear_get_goals_inside_limits_and_caps(sim_rig) -> None:
    """BUS_DOWN_S (0.15 s) is longer than the shipped rig's 100 ms Bus Watchdog, which fires only
    when the host stops sending. While no reply comes but the servos still hear the host (a tty
    layer late, a broken reply line), the host goes on writing goals every frame, each inside the
    joint limits and its speed cap for the time since the last write (the gate bounds goals
    against what it last wrote, not against what it read), so no servo's watchdog fires; then the
    fault's policy eases to neutral under the same bounds. (When the bus is really gone the servos
    hear nothing and their watchdog stops them where they are, ~50 ms before nsa reports it.)"""
    from robot.dynamixel.tables import BUS_WATCHDOG_FIRED, Reg

    rig = sim_rig.rig
    gate = sim_rig.gate()
    with gate:
        be = gate.backend
        lo = {n: be.tick_limits[n][0] for n in rig.servo_names}
        hi = {n: be.tick_limits[n][1] for n in rig.servo_names}
        period = 1.0 / rig.frame_rate
        speed = {s.name: s.max_speed * be.units[s.name].ticks_per_rad for s in rig.servos}   # ticks/s

        def goals() -> dict[str, int]:
            return {s.name: sim_rig.chain.servo(s.id).get(Reg.GOAL_POSITION) for s in rig.servos}

        written: list[tuple[float, dict[str, int]]] = []   # (the gate's time of each goal write, goals)
        real_write = be.write_targets

        def write_targets(targets):
            now = sim_rig.chain.now   # (the gate's clock as it bounds the step: the write's start)
            real_write(targets)
            g = goals()
            if not written:
                written.append((now, g))
                return
            t_prev, g_prev = written[-1]
            for n in rig.servo_names:
                assert lo[n] <= g[n] <= hi[n], (n, g[n])
                # one tick of rounding: the gate bounds radians, the servo holds ticks
                assert abs(g[n] - g_prev[n]) <= speed[n] * min(now - t_prev, period) + 1.0, (n, g_prev[n], g[n])
            written.append((now, g))

        be.write_targets = write_targets
        sim_rig.frames(gate, 10)
        for s in rig.servos:
            sim_rig.chain.drop_replies(s.id, count=10_000)
        t0 = sim_rig.chain.now
        frames = 0
        while gate.mode != "fault" or frames < 40:   # the window, then 40 frames of the fault's policy
            far = {n: (10.0 if frames % 2 else -10.0) for n in rig.servo_names}   # outside every limit
            sim_rig.frames(gate, 1, lambda k: {} if gate.mode == "fault" else far)
            gate.tick()
            frames += 1
            assert not [s.id for s in rig.servos
                        if sim_rig.chain.servo(s.id).get(Reg.BUS_WATCHDOG) == BUS_WATCHDOG_FIRED]
            assert frames < 200, "no bus-wide failure"
        assert gate.fault.servo is None and "bus-wide failure" in gate.fault.message
        assert gate.fault.time - t0 >= BUS_DOWN_S > rig.safety.bus_watchdog_ms / 1000.0
        # the servos were fed throughout: no gap between goal writes near their watchdog's time
        times = [t for t, _ in written]
        assert max(b - a for a, b in zip(times, times[1:])) < 2 * period
        assert times[-1] > gate.fault.time and gate.fault.action == "neutral"
