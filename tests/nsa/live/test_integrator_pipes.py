"""nsa driven by another program over pipes (docs/results/integrator_walkthrough.md): a stderr
whose reader went away (a supervisor that stopped reading it, journald restarted under a
systemd service) costs the log lines, not the run: the JSON document still reaches stdout, the
exit code is the run's, and the work folder's record of nsa's files is written, so the next
replay into it is not refused."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from nsa.io.audio import save_audio


def test_a_closed_stderr_loses_the_log_lines_not_the_json_or_the_outputs(tiny_bank_dir, corpus_clips, tmp_path):
    clip = save_audio(tmp_path / "laugh.wav", corpus_clips["laugh"][: int(1.0 * 48000)], 48000)
    cmd = [sys.executable, "-m", "nsa.cli", "replay", str(clip), "--backend", "mock", "--fast",
           "--model", str(tiny_bank_dir), "--out", str(tmp_path / "out"), "--json"]
    r, w = os.pipe()
    os.close(r)   # nobody reads stderr: every write to it fails with EPIPE
    try:
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=w, text=True, timeout=600)
    finally:
        os.close(w)
    assert p.returncode == 0
    s = json.loads(p.stdout)
    assert s["stop_reason"] == "end of clip" and s["frames_played"] == s["frames"] > 0
    assert (tmp_path / "out" / ".nsa-outputs.json").is_file()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
