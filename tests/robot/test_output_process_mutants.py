"""nsa/live/output_process.py under mutation, session 26 (docs/results/safety_mutation.md,
"Session 26: S"): the holes its mutants showed, closed. "op N" are ids of that session's listing
(serve, poll, check, _kill and torque_report). The output process is started for real (a
spawned interpreter); where no bus is needed its gate is the mock backend's, built in the child."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from nsa.live.output import OutputStopped
from nsa.live.output_process import OutputSettings, ProcessGate
from robot.errors import RigConfigError
from robot.simulated.pty import PtyChain
from tests.robot.test_output_process import FPS, PARENT, goal_chain, put_frames, torque_all_off, wait_for


def _mock_gate():
    from robot.config import load_rig
    from robot.safety import SafetyGate
    from robot.simulated import MockBackend

    rig = load_rig()
    return SafetyGate(MockBackend(rig), rig), None


def _build_fails():
    """A builder that fails in the child before any gate exists (a broken calibration file, a
    backend the CLI refuses): nothing was connected."""
    raise RigConfigError("calibration.json: servo jaw: min 3.5 is above max 1.2")


def _build_warns():
    logging.getLogger("nsa.live.output_process").warning("a warning from the output process")
    return _mock_gate()


def _settings(**kw) -> OutputSettings:
    return OutputSettings(rate_hz=100.0, frame_period_s=1 / FPS, realtime_priority=False, **kw)


def test_a_builder_that_fails_is_one_clear_error_and_the_child_ends_cleanly(rig, capfd) -> None:
    """op 11 (``gate = None`` before ``build()`` deleted): the builder's error still reached the
    parent, but the child then crashed in its report (UnboundLocalError, a traceback on the
    user's terminal) and left its shared memory behind."""
    gate = ProcessGate(_build_fails, rig.servo_names, _settings())
    with pytest.raises(RigConfigError, match="calibration.json: servo jaw"):
        gate.__enter__()
    assert gate.output.proc is None and gate.output.ring is None
    err = capfd.readouterr().err
    assert "Traceback" not in err and "UnboundLocalError" not in err and "leaked" not in err, err[-2000:]


def test_the_output_process_s_log_lines_say_whose_they_are(rig, capfd) -> None:
    """op 0 (the child's ``logging.basicConfig`` deleted): its warnings came out bare, not as
    "nsa output: WARNING ..." (which of the two processes said it)."""
    gate = ProcessGate(_build_warns, rig.servo_names, _settings())
    with gate:
        gate.output.start()
        put_frames(gate.output, np.array([s.neutral for s in rig.servos]), 5)
    err = capfd.readouterr().err
    assert "nsa output: WARNING a warning from the output process" in err, err[-2000:]


def test_ctrl_c_to_the_whole_group_is_the_parent_s_stop_and_the_record_is_whole(rig) -> None:
    """op 1 (the child's SIGINT ignore deleted): Ctrl-C reaches every process of the terminal's
    group. The child then stopped on its own KeyboardInterrupt, mid-tick: the servos still went
    torque off (its gate's exit), but the session's record lost the output's part (sends,
    frames received, bus counts: ``--stats``) and said an error instead of the stop."""
    chain = goal_chain(rig)
    jaw = rig.servo("jaw").id
    with PtyChain(chain, realtime=True) as pty:
        parent = subprocess.Popen([sys.executable, "-c", PARENT, pty.path], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, start_new_session=True)
        try:
            parent.stdout.readline()
            assert wait_for(lambda: chain.servo(jaw).torque, 30), parent.stderr.read()
            assert wait_for(lambda: len(chain.goals) > 30, 10)
            os.killpg(parent.pid, signal.SIGINT)
            out, err = parent.communicate(timeout=30)
        finally:
            if parent.poll() is None:
                parent.kill()
                parent.wait(10)
    assert torque_all_off(chain, rig) and "torque off: 18/18 servos confirmed" in err, err[-2000:]
    stats = json.loads(out.strip().splitlines()[-1])
    assert stats["stop"] == "stop" and "error" not in stats, stats
    assert stats.get("frames_received", 0) > 0 and stats.get("sends", 0) > 0, stats
    assert (stats.get("bus") or {}).get("transfers", 0) > 0, stats


def _gc_reporting_gate():
    """A mock gate whose 10th write reports the collector's state during a tick, as an error."""
    import gc

    from robot.config import load_rig
    from robot.safety import SafetyGate
    from robot.simulated import MockBackend

    class Reporting(MockBackend):
        writes = 0

        def write_targets(self, targets):
            Reporting.writes += 1
            if Reporting.writes == 10:
                raise RuntimeError(f"collector enabled={gc.isenabled()} frozen={gc.get_freeze_count()}")
            super().write_targets(targets)

    rig = load_rig()
    return SafetyGate(Reporting(rig), rig), None


def test_the_collector_never_runs_inside_a_tick(rig) -> None:
    """op 18, 19 (``gc.freeze()`` / ``gc.disable()`` deleted): what the child built before it
    plays is frozen out of the collector, and the collector is off while a tick writes the bus
    (it runs only in a tick's slack, ``_Collector``), so a collection of the whole heap never
    delays a goal write."""
    gate = ProcessGate(_gc_reporting_gate, rig.servo_names, _settings())
    with gate:
        out = gate.output
        out.start()
        with pytest.raises(OutputStopped) as err:
            put_frames(out, np.array([s.neutral for s in rig.servos]), 300)
    msg = str(err.value)
    assert "collector enabled=False" in msg, msg
    assert int(msg.split("frozen=")[1].split()[0].rstrip(":;,")) > 1000, msg


def test_every_frame_the_parent_puts_is_received_the_first_included(rig) -> None:
    """op 27 (the ring read from slot 1: the first motion frame skipped), op 30, 31 (the count
    starting at 1 or -1): each of the n frames put reaches the child's schedule, and the record
    says n."""
    gate = ProcessGate(_mock_gate, rig.servo_names, _settings())
    with gate:
        gate.output.start()
        put_frames(gate.output, np.array([s.neutral for s in rig.servos]), 12)
    stats = gate.output.stats()
    assert stats["frames_received"] == 12 and stats["torn_reads"] == 0, stats


def test_the_record_has_the_run_s_own_cpu_delays_and_the_trace_when_asked(rig, tmp_path, monkeypatch) -> None:
    """op 61-63 (the run's stolen CPU and run delay: dropped, or the absolute counters added
    instead of the run's difference), op 64, 65 (``NSA_OUTPUT_TRACE`` ignored: bench_latency's
    tick trace not written)."""
    import time

    from nsa.live.output_process import TRACE_ENV

    trace = tmp_path / "trace.npz"
    monkeypatch.setenv(TRACE_ENV, str(trace))
    gate = ProcessGate(_mock_gate, rig.servo_names, _settings())
    t0 = time.monotonic()
    with gate:
        gate.output.start()
        put_frames(gate.output, np.array([s.neutral for s in rig.servos]), 30)
    took = time.monotonic() - t0
    cycles = gate.output.stats()["cycles"]
    # the child's run delay and the machine's steal over this run only: at most its length (per
    # CPU for the steal), never the counters since boot
    assert 0.0 <= cycles["run_delay_s"] <= took, cycles
    assert 0.0 <= cycles["steal_s"] <= 2 * took, cycles
    assert trace.is_file() and len(np.load(trace)["rows"]) >= 30


def test_the_torque_line_of_a_session_in_the_output_process_says_what_is_true() -> None:
    """op 143-152 (``_RemoteBackend.torque_report``, the last line's source): the child's own
    report when it made one; none (torque left on) when it ended holding by the rig's safe
    state; "every servo unconfirmed" when torque went on and the child was lost before it
    could report; nothing when it never got ready (no torque was switched on)."""
    from nsa.live.output_process import OutputProcess, _RemoteBackend
    from robot.backend import TorqueReport

    unconfirmed = TorqueReport(2, (), ("jaw", "lid_l"), 100)
    owner = OutputProcess(_mock_gate, ("jaw", "lid_l"), _settings(torque_unconfirmed=unconfirmed))
    rb = _RemoteBackend(owner)
    assert rb.torque_report is None                                   # never ready, no report
    confirmed = TorqueReport(2, ("jaw", "lid_l"), (), 100)
    owner.report = {"torque_report": confirmed}
    assert rb.torque_report is confirmed                              # not ready, but it reported
    owner.ready = {"pid": 1}
    assert rb.torque_report is confirmed                              # ready, its own report
    owner.report = {"torque_report": None, "torque_on": True}
    assert rb.torque_report is None                                   # ended holding torque
    owner.report = {"torque_report": None, "torque_on": False}
    assert rb.torque_report is unconfirmed                            # ended, no report of its torque-off
    owner.report = None
    assert rb.torque_report is unconfirmed                            # lost after torque on
    assert unconfirmed.line().startswith("torque off: 0/2 servos confirmed")


def test_check_on_an_output_that_is_not_running_does_nothing(rig) -> None:
    """op 97-101 (``check``'s early return deleted or inverted): before ``launch`` and after the
    session stopped there is no child to watch; a frame loop's last pass that checks then got
    an AttributeError instead of nothing."""
    gate = ProcessGate(_mock_gate, rig.servo_names, _settings())
    gate.output.check()                    # before launch
    with gate:
        gate.output.start()
        put_frames(gate.output, np.array([s.neutral for s in rig.servos]), 5)
    gate.output.check()                    # after the stop (the child reaped)
    assert gate.output.proc is None and gate.output.lost is None
