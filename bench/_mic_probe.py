"""bench/_live_probe.py plus PortAudio's own capture delay per callback and every goal write
at the mock backend, for bench_mic.py:

    python bench/_mic_probe.py STAMPS.json ADC.json GOALS.json live --device NAME --backend mock ...

ADC.json: per callback, ``time.currentTime - time.inputBufferAdcTime`` (s): how long before the
callback PortAudio says the block's first sample was captured (the device's and the sound
server's buffering). GOALS.json: every ``MockBackend.write_targets`` (CLOCK_MONOTONIC s, the
servos' targets in rad), the mock's side of the goal writes a servo bus would carry. The player mode times `paplay -v`'s playback-position reports in a process
of its own (no extra thread in the benchmark's rig process):

    python bench/_mic_probe.py --player WAV SINK LATENCY_MS OUT.json
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def player(wav: str, sink: str, latency_ms: str, out_path: str) -> int:
    pairs: list[tuple[float, float]] = []
    underruns = 0
    p = subprocess.Popen(["paplay", "-v", f"--device={sink}", f"--latency-msec={latency_ms}", wav],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    assert p.stderr is not None
    for line in p.stderr:
        t = time.monotonic()
        if line.startswith("Time: ") and float(line.split()[1]) > 0:
            pairs.append((t, float(line.split()[1])))
        elif "underrun" in line:
            underruns += 1
    Path(out_path).write_text(json.dumps({"pairs": pairs, "underruns": underruns, "exit": p.wait()}))
    return 0


def main(argv: list[str]) -> int:
    if argv[:1] == ["--player"]:
        return player(*argv[1:5])
    from nsa.live.sources import MicSource
    from robot.simulated.mock import MockBackend

    adc_path, goals_path = argv[1], argv[2]
    delays: list[float] = []
    goals: list[tuple[float, dict[str, float]]] = []
    write_targets = MockBackend.write_targets

    def stamped_write(self: MockBackend, targets):  # type: ignore[no-untyped-def]
        goals.append((time.monotonic(), {k: float(v) for k, v in targets.items()}))
        return write_targets(self, targets)

    MockBackend.write_targets = stamped_write  # type: ignore[method-assign]
    callback = MicSource._callback

    def stamped(self: MicSource, indata, frames, t, status):  # type: ignore[no-untyped-def]
        callback(self, indata, frames, t, status)
        delays.append(t.currentTime - t.inputBufferAdcTime)

    MicSource._callback = stamped  # type: ignore[method-assign]
    import _live_probe

    try:
        return _live_probe.main([argv[0], *argv[3:]])
    finally:
        Path(adc_path).write_text(json.dumps(delays))
        Path(goals_path).write_text(json.dumps(goals))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
