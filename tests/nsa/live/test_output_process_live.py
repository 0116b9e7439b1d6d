"""A live session whose output is the output process (what ``nsa live --backend dynamixel`` runs):
the frame loop's frames reach the simulated Protocol 2.0 chain on a pty through it, the stats say
so, and the session ends torque-off at the end of input and on Ctrl-C."""

from __future__ import annotations

import time

import numpy as np

from nsa.live.config import LiveConfig
from nsa.live.pipeline import LivePipeline
from nsa.live.sources import ArraySource
from robot.simulated.pty import PtyChain
from tests.robot.test_output_process import goal_chain, process_gate, torque_all_off

SR = 48000


def _clip(corpus_clips) -> np.ndarray:
    x = corpus_clips["laugh"][: int(1.5 * SR)]
    sig = np.concatenate([np.zeros(SR // 2), x * (0.5 / np.abs(x).max()), np.zeros(SR // 4)]).astype(np.float32)
    return sig + np.random.default_rng(5).normal(0, 1e-3, len(sig)).astype(np.float32)


def _session(tiny_bank, tiny_retarget, rig, sig, observer=None):
    chain = goal_chain(rig)
    with PtyChain(chain, realtime=True) as pty:
        gate = process_gate(rig, pty.path)
        pipe = LivePipeline(tiny_bank, tiny_retarget, gate, config=LiveConfig.load(output_hz=100.0),
                            observer=observer)
        pipe.warm_up()
        res = pipe.run(ArraySource(sig, SR, realtime=True), paced=True)
        time.sleep(0.05)
    return chain, gate, res




def test_a_live_session_drives_the_bus_from_the_output_process(tiny_bank, tiny_retarget, rig, corpus_clips):
    chain, gate, res = _session(tiny_bank, tiny_retarget, rig, _clip(corpus_clips))
    assert res.stop_reason == "end of input"
    out = res.stats["output"]
    assert out["mode"] == "process" and out["stop"] == "stop"
    assert out["frames_received"] == res.frames and out["torn_reads"] == 0
    assert out["sends"] > 1.4 * res.frames            # 100 Hz against 60 frames a second
    assert out["priority"]["requested"] and "policy" in out["priority"]
    assert res.stats["gate"]["frames"] >= out["sends"]  # the child's gate: every command through it
    assert res.stats["fault"] is None
    assert len(chain.goals) >= out["sends"]
    assert torque_all_off(chain, rig)
    assert gate.backend.torque_report.line() == "torque off: 18/18 servos confirmed"


def test_ctrl_c_in_the_frame_loop_stops_the_output_process_torque_off(tiny_bank, tiny_retarget, rig, corpus_clips):
    def observer(t, *_):
        if t >= 0.7:
            raise KeyboardInterrupt

    chain, gate, res = _session(tiny_bank, tiny_retarget, rig, _clip(corpus_clips), observer)
    assert res.stop_reason == "interrupted"
    assert res.stats["output"]["stop"] == "stop"
    assert torque_all_off(chain, rig)
    assert gate.output.proc is None     # the child was joined, not left running
