"""No false watchdog at start: a device that takes seconds to deliver its first block (a PulseAudio
null sink: 1.1-2.0 s) made every `nsa live` print "watchdog: no new target for 251 ms -> neutral"
(mock, sim and the Dynamixel output process alike): the gate's watchdog is armed when the servos
are connected, and the frame loop sent nothing until audio came. Now the frame loop holds the
rest pose until its first frame. The watchdog is not weakened: targets that stop once motion has
started, or a frame loop that hangs before its first audio, still trip it."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from nsa.live.config import LiveConfig
from nsa.live.pipeline import LivePipeline
from robot.simulated.pty import PtyChain
from tests.nsa.live.test_source_start import SR, _SlowStart
from tests.robot.test_output_process import goal_chain, process_gate, torque_all_off

WATCHDOG = "watchdog: no new target"


class _StallAfter(_SlowStart):
    """First block after ``delay_s``; after ``at_s`` of audio the device delivers nothing for
    ``pause_s`` (less than the lost-device limit), then the rest."""

    def __init__(self, signal: np.ndarray, delay_s: float, at_s: float, pause_s: float):
        super().__init__(signal, delay_s)
        self.at, self.pause_s = int(at_s * SR), pause_s

    def _next_block(self) -> bool:
        if self.pause_s and self._pos >= self.at:
            self._stop.wait(self.pause_s)
            self.pause_s = 0.0
        return super()._next_block()


class _LoopHangs(_SlowStart):
    """The frame loop itself is held for ``hang_s`` in its first read, before any audio came."""

    def __init__(self, signal: np.ndarray, delay_s: float, hang_s: float):
        super().__init__(signal, delay_s)
        self.hang_s = hang_s

    def read_into(self, out: np.ndarray) -> int:
        if self.hang_s:
            time.sleep(self.hang_s)
            self.hang_s = 0.0
        return super().read_into(out)


def _mock_run(tiny_bank, tiny_retarget, rig, source, output_hz: float, caplog):
    from robot.safety import SafetyGate
    from robot.simulated import MockBackend

    mock = MockBackend(rig)
    gate = SafetyGate(mock, rig)
    pipe = LivePipeline(tiny_bank, tiny_retarget, gate, config=LiveConfig.load(output_hz=output_hz))
    with caplog.at_level(logging.WARNING, logger="robot.safety"):
        res = pipe.run(source, paced=True)
    return res, gate, mock, [r.getMessage() for r in caplog.records if WATCHDOG in r.getMessage()]


# 120 Hz: the output thread (the default); 0: the frame loop sends one command per motion frame
OUTPUTS = pytest.mark.parametrize("output_hz", [120.0, 0.0], ids=["output-thread", "frame-loop"])


@OUTPUTS
def test_a_first_block_after_1_5_s_trips_no_watchdog(tiny_bank, tiny_retarget, rig, output_hz, caplog) -> None:
    res, gate, mock, lines = _mock_run(tiny_bank, tiny_retarget, rig,
                                       _SlowStart(np.zeros(SR // 2, np.float32), delay_s=1.5), output_hz, caplog)
    assert res.stop_reason == "end of input" and res.frames == 30
    assert lines == [] and gate.stats.watchdog_trips == 0 and gate.fault is None
    # the wait was not silent: the gate was fed the rest pose all along (1.5 s at >= 60 a second)
    assert gate.stats.frames >= 1.5 * 60 * 0.8
    assert not any(mock.torque.values())


@OUTPUTS
def test_a_stall_after_motion_started_still_trips_the_watchdog(tiny_bank, tiny_retarget, rig, output_hz,
                                                               caplog) -> None:
    src = _StallAfter(np.zeros(SR, np.float32), delay_s=1.0, at_s=0.4, pause_s=0.7)
    res, gate, mock, lines = _mock_run(tiny_bank, tiny_retarget, rig, src, output_hz, caplog)
    assert res.stop_reason == "end of input" and res.frames == 60
    assert gate.stats.watchdog_trips == 1 and len(lines) == 1, lines
    assert not any(mock.torque.values())


def test_a_frame_loop_that_hangs_before_its_first_audio_trips_the_watchdog(tiny_bank, tiny_retarget, rig,
                                                                           caplog) -> None:
    # (the output thread keeps ticking: only the rest pose from a running frame loop feeds the gate)
    src = _LoopHangs(np.zeros(SR // 2, np.float32), delay_s=1.0, hang_s=0.6)
    res, gate, mock, lines = _mock_run(tiny_bank, tiny_retarget, rig, src, 120.0, caplog)
    assert res.stop_reason == "end of input"
    assert gate.stats.watchdog_trips == 1 and len(lines) == 1, lines


def test_the_output_process_waits_for_a_slow_first_block_without_a_watchdog(tiny_bank, tiny_retarget, rig,
                                                                           capfd) -> None:
    """What `nsa live --backend dynamixel` runs: the output process's gate on the simulated
    Protocol 2.0 chain; its log is the child's stderr."""
    chain = goal_chain(rig)
    with PtyChain(chain, realtime=True) as pty:
        gate = process_gate(rig, pty.path)
        pipe = LivePipeline(tiny_bank, tiny_retarget, gate, config=LiveConfig.load(output_hz=100.0))
        pipe.warm_up()
        res = pipe.run(_SlowStart(np.zeros(SR // 2, np.float32), delay_s=1.5), paced=True)
        time.sleep(0.05)
    err = capfd.readouterr().err
    assert res.stop_reason == "end of input" and res.stats["fault"] is None
    assert res.stats["gate"]["watchdog_trips"] == 0 and WATCHDOG not in err, err[-2000:]
    assert res.stats["output"]["sends"] >= 1.5 * 100 * 0.8   # the rest pose went out while it waited
    assert torque_all_off(chain, rig)
