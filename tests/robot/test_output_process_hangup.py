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
