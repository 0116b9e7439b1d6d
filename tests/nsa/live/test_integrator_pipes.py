"""nsa driven by another program (docs/results/integrator_walkthrough.md).

- A stderr whose reader went away (a supervisor that stopped reading it, journald restarted
  under a systemd service) costs the log lines, not the run: the JSON document still reaches
  stdout, the exit code is the run's, and the work folder's record of nsa's files is written,
  so the next replay into it is not refused.
- A second signal while the first one's safe stop runs (Ctrl-C pressed twice, a supervisor that
  sends SIGINT then SIGTERM) does not cut the stop short: before, it could land inside the
  torque-off transfer, leaving torque on while the last line said "torque off: it was never
  switched on".
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from nsa.io.audio import save_audio


@pytest.mark.parametrize("unbuffered", [False, True])
def test_a_closed_stderr_loses_the_log_lines_not_the_json_or_the_outputs(tiny_bank_dir, corpus_clips, tmp_path,
                                                                         unbuffered):
    # a service's stderr is buffered (no PYTHONUNBUFFERED): the lines it could not write stay in
    # the buffer, and the interpreter's last flush failed on them with exit code 120
    clip = save_audio(tmp_path / "laugh.wav", corpus_clips["laugh"][: int(1.0 * 48000)], 48000)
    cmd = [sys.executable, "-m", "nsa.cli", "replay", str(clip), "--backend", "mock", "--fast",
           "--model", str(tiny_bank_dir), "--out", str(tmp_path / "out"), "--json"]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    if unbuffered:
        env["PYTHONUNBUFFERED"] = "1"
    r, w = os.pipe()
    os.close(r)   # nobody reads stderr: every write to it fails with EPIPE
    try:
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=w, text=True, timeout=600, env=env)
    finally:
        os.close(w)
    assert p.returncode == 0
    s = json.loads(p.stdout)
    assert s["stop_reason"] == "end of clip" and s["frames_played"] == s["frames"] > 0
    assert (tmp_path / "out" / ".nsa-outputs.json").is_file()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]


@pytest.mark.slow   # ~6 s a trial (the tiny bank and its classifier load in a fresh process)
@pytest.mark.parametrize("second", ["SIGINT", "SIGTERM"])
def test_a_second_signal_during_the_safe_stop_does_not_cut_it_short(tiny_bank_dir, corpus_clips, rig, tmp_path,
                                                                    second):
    from tests.robot.chain_process import ChainProcess

    x = corpus_clips["laugh"][: int(1.5 * 48000)]
    clip = save_audio(tmp_path / "long.wav", np.tile(x, 6), 48000)
    jaw = rig.servo("jaw").id
    for trial in range(2):
        with ChainProcess() as (chain, pty):
            proc = subprocess.Popen([sys.executable, "-m", "nsa.cli", "replay", str(clip), "--backend", "dynamixel",
                                     "--port", pty.path, "--model", str(tiny_bank_dir), "--out", str(tmp_path / "out")],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            try:
                deadline = time.monotonic() + 300
                while not chain.servo(jaw).torque and proc.poll() is None and time.monotonic() < deadline:
                    time.sleep(0.01)
                assert chain.servo(jaw).torque, "playback never started"
                time.sleep(0.3)
                proc.send_signal(signal.SIGINT)
                proc.send_signal(getattr(signal, second))   # at once: it lands in the safe stop
                _, err = proc.communicate(timeout=60)
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
            left_on = [sv.name for sv in rig.servos if chain.servo(sv.id).torque]
        assert not left_on, f"trial {trial}: torque left on: {left_on}\n{err[-1500:]}"
        assert "torque off: 18/18 servos confirmed" in err, f"trial {trial}:\n{err[-1500:]}"
        assert proc.returncode == 130 and "Traceback" not in err, err[-1500:]
