"""A closed terminal (SIGHUP to the whole foreground process group: an ssh session that drops
while ``nsa live --backend dynamixel`` runs in it) is a safe stop, as Ctrl-C and systemd's stop
(SIGTERM to every process of the unit) are: torque off on every servo, no traceback.

Before: the output process and multiprocessing's resource tracker kept SIGHUP's default action
and died with the parent's session, so the parent's safe stop found no process owning the bus
("torque off: 0/18 servos confirmed", the head left holding torque) and the tracker's relaunch
printed a KeyError traceback. Found by the session-25 integrator walkthrough
(docs/results/integrator_walkthrough.md)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from robot.simulated.pty import PtyChain
from tests.robot.test_output_process import PARENT, _alive, goal_chain, torque_all_off, wait_for


@pytest.mark.parametrize("signame", ["SIGHUP", "SIGTERM", "SIGINT"])
def test_a_signal_to_the_whole_process_group_leaves_the_servos_torque_off(rig, signame):
    chain = goal_chain(rig)
    jaw = rig.servo("jaw").id
    with PtyChain(chain, realtime=True) as pty:
        # a session of its own: the group signal reaches the parent, the output process and the
        # resource tracker (as a terminal's hangup or systemd's KillMode=control-group does), not pytest
        parent = subprocess.Popen([sys.executable, "-c", PARENT, pty.path], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, start_new_session=True)
        try:
            child = int(parent.stdout.readline().split()[0])
            assert wait_for(lambda: chain.servo(jaw).torque, 30), parent.stderr.read()
            assert wait_for(lambda: len(chain.goals) > 30, 10)      # it is playing
            os.killpg(parent.pid, getattr(signal, signame))
            _, err = parent.communicate(timeout=30)
            assert torque_all_off(chain, rig), f"torque left on after {signame} to the group:\n{err[-2000:]}"
            assert "torque off: 18/18 servos confirmed" in err, err[-2000:]
            assert "Traceback" not in err and "resource_tracker" not in err, err[-2000:]
            assert wait_for(lambda: not _alive(child), 5.0) is not None, "the output process outlived the stop"
        finally:
            if parent.poll() is None:
                parent.kill()
                parent.wait(10)


# How late a pty hands the chain what the host wrote, on a loaded 2-core host: gaps of up to 146 ms
# between packets reaching the chain beside two CPU hogs (session 27, load 6-10); no real servo's
# line has this, a USB adapter's transmit path does not go through the tty worker.
PTY_LATE_S = 0.2


def test_sigkill_of_the_whole_group_leaves_the_servos_stopped_by_their_watchdog_torque_on(rig):
    """SIGKILL to every process of ``nsa live --backend dynamixel`` (systemd after its stop timeout,
    ``kill -9 -PGID``): nothing is left to switch torque off, and docs/JSON.md says the servos' own
    Bus Watchdog stops them, torque on. On the simulated chain's control table (address 98, units
    of 20 ms): armed at 100 ms by the shipped rig, every servo stops within that time of the last
    packet it heard, holds torque where it stopped (it does not drop, it does not move on), and
    refuses goal writes until a host writes 0 there, which the next connect does."""
    from robot.dynamixel.backend import DynamixelBackend
    from robot.dynamixel.tables import BUS_WATCHDOG_FIRED, Reg
    from robot.simulated.protocol import ERR_DATA_RANGE

    chain = goal_chain(rig)
    limit_s = rig.safety.bus_watchdog_ms / 1000.0
    units = rig.safety.bus_watchdog_ms // 20
    with PtyChain(chain, realtime=True) as pty:
        parent = subprocess.Popen([sys.executable, "-c", PARENT, pty.path], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, start_new_session=True)
        try:
            child = int(parent.stdout.readline().split()[0])
            jaw = rig.servo("jaw").id
            assert wait_for(lambda: chain.servo(jaw).torque, 30), parent.stderr.read()
            assert wait_for(lambda: len(chain.goals) > 30, 10)      # it is playing
            # armed (a servo may have fired already: a loaded pty hands it packets 100+ ms late)
            assert all(chain.servo(s.id).get(Reg.BUS_WATCHDOG) in (units, BUS_WATCHDOG_FIRED) for s in rig.servos)
            os.killpg(parent.pid, signal.SIGKILL)
            t_kill = pty.clock()
            parent.communicate(timeout=30)
            assert wait_for(lambda: not _alive(child), 5.0) is not None, "the output process outlived SIGKILL"
            assert wait_for(lambda: all(chain.servo(s.id).watchdog_fired for s in rig.servos), 2.0) is not None
            time.sleep(0.2)   # braking from the speed it had when it fired is over
            held = {s.name: chain.servo(s.id).get(Reg.PRESENT_POSITION) for s in rig.servos}
            time.sleep(0.5)
            for s in rig.servos:
                sv = chain.servo(s.id)
                # stopped within the watchdog time of the last packet it heard, which left the host
                # before the kill (a pty's tty worker may hand it over up to PTY_LATE_S later)
                assert sv.watchdog_fired_at <= t_kill + limit_s + PTY_LATE_S, (s.name, sv.watchdog_fired_at - t_kill)
                assert sv.torque and sv.get(Reg.BUS_WATCHDOG) == BUS_WATCHDOG_FIRED, s.name
                assert abs(sv.get(Reg.PRESENT_POSITION) - held[s.name]) <= 2, s.name   # it holds still
                goal = sv.get(Reg.GOAL_POSITION)
                assert sv.write(116, (goal + 100).to_bytes(4, "little")) == ERR_DATA_RANGE, s.name
                assert sv.get(Reg.GOAL_POSITION) == goal
        finally:
            if parent.poll() is None:
                parent.kill()
                parent.wait(10)
        # the next program on the bus clears it at connect and arms it again once every servo is
        # set up: the chain's record of what it took at address 98 (the register's value after
        # connect proves neither: the arming is a broadcast with no reply, and a servo armed and
        # then not fed fires again 100 ms later)
        taken: list[tuple[int, int, int]] = []   # (id, value, status error) of each write to 98
        write = chain._write

        def record(servo, addr, data):
            err = write(servo, addr, data)
            if addr == servo.spec.addr(Reg.BUS_WATCHDOG)[0]:
                taken.append((servo.id, data[0], err))
            return err

        chain._write = record
        with DynamixelBackend(rig, pty.path) as backend:
            backend.enable_torque(["jaw"])   # replies from the jaw: the chain has taken the arming before
            for s in rig.servos:
                assert [(v, e) for i, v, e in taken if i == s.id] == [(0, 0), (units, 0)], (s.name, taken)
            # armed only after the last servo's setup: armed one by one, the first fired again before
            # anything reached it after its own setup (a restart after a kill faulted, test_watchdog.py)
            assert max(k for k, (_, v, _) in enumerate(taken) if v == 0) < \
                min(k for k, (_, v, _) in enumerate(taken) if v == units), taken
            before = chain.servo(jaw).get(Reg.GOAL_POSITION)
            target = backend.units["jaw"].to_rad(before) + 0.05
            lo, hi = backend.tick_limits["jaw"]
            want = min(max(backend.units["jaw"].to_ticks(target), lo), hi)
            assert want != before
            # goals are taken again, sent every 20 ms as a frame loop does: after a host stall of
            # 100 ms (this loaded machine) the servos fire again, and the frame that finds them holds
            # them where they stopped (write_targets' recovery); the next frame's goal is taken
            # (a SYNC_WRITE has no reply: the chain takes it when the pty hands it over)
            assert wait_for(lambda: (backend.write_targets({"jaw": target}),
                                     chain.servo(jaw).get(Reg.GOAL_POSITION) == want)[1], 2.0, step=0.02) is not None
