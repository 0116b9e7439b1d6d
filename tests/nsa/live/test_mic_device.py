"""`nsa live` from a real PortAudio input device: a private PulseAudio server whose null sink's
monitor is the microphone (tools/virtual_mic.py), a corpus laugh played into it with `paplay`,
`nsa live` reading it through sounddevice -> PortAudio (ALSA) -> alsa-plugins' pulse PCM, as a
user's USB or built-in microphone is read on a Linux desktop. Skips, saying why, where
PulseAudio or PortAudio is not installed (`.ci/run` installs them) or the server cannot start.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from nsa.io.audio import save_audio
from tools.virtual_mic import VirtualMic, missing

READY = "Ctrl-C stops safely"


def _why_not() -> str | None:
    why = missing()
    if why:
        return f"no virtual microphone: {why}"
    try:
        import sounddevice  # noqa: F401
    except OSError as e:
        return f"PortAudio is not installed ({e})"
    return None


# Skipped at collection, not in the vmic fixture: pytest sets up the session-scoped fixtures
# first (the corpus clips, the tiny bank: ~10 s), and a skip there came after building them.
_WHY = _why_not()
pytestmark = pytest.mark.skipif(_WHY is not None, reason=str(_WHY))


@pytest.fixture(scope="module")
def vmic(tmp_path_factory):
    mic = VirtualMic(tmp_path_factory.mktemp("pulse"))
    try:
        mic.start()
    except RuntimeError as e:
        pytest.skip(f"PulseAudio would not start here: {e}")
    yield mic
    mic.stop()


@pytest.fixture(scope="module")
def laugh_wavs(corpus_clips, tmp_path_factory) -> dict[int, Path]:
    """A corpus laugh with 0.5 s of quiet around it, at 48 kHz mono and 44.1 kHz stereo."""
    import soundfile as sf
    from scipy.signal import resample_poly

    rng = np.random.default_rng(3)
    x = corpus_clips["laugh"]
    sig = np.concatenate([rng.normal(0, 1e-4, 24000), x * (0.5 / np.abs(x).max()),
                          rng.normal(0, 1e-4, 48000)]).astype(np.float32)
    d = tmp_path_factory.mktemp("clips")
    y = resample_poly(sig, 147, 160).astype(np.float32)
    sf.write(d / "laugh44_stereo.wav", np.stack([y, y], axis=1), 44100, subtype="PCM_16")
    return {48000: save_audio(d / "laugh48.wav", sig, 48000), 44100: d / "laugh44_stereo.wav"}


class Live:
    """`nsa live` as a process on the virtual mic's server; ``ready`` once it listens."""

    def __init__(self, mic: VirtualMic, *args: str):
        self.proc = subprocess.Popen([sys.executable, "-m", "nsa.cli", "live", *args], env=mic.env(),
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.err: list[str] = []
        self.ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.err.append(line)
            if READY in line:
                self.ready.set()

    def wait_ready(self, timeout: float = 120) -> None:
        t_end = time.monotonic() + timeout
        while not self.ready.wait(0.1):
            assert self.proc.poll() is None and time.monotonic() < t_end, "".join(self.err)[-3000:]

    def finish(self, timeout: float = 60) -> tuple[int, str, str]:
        assert self.proc.stdout is not None
        out = self.proc.stdout.read()     # (stderr is the reader thread's)
        self.proc.wait(timeout=timeout)
        self._reader.join(timeout=5)
        return self.proc.returncode, out, "".join(self.err)


def test_the_virtual_mics_are_listed_by_name(vmic) -> None:
    r = subprocess.run([sys.executable, "-m", "nsa.cli", "devices", "--json"], env=vmic.env(),
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    inputs = json.loads(r.stdout)["audio_inputs"]
    names = [d["name"] for d in inputs]
    assert {"nsa_mic48", "nsa_mic44"} <= set(names), names
    assert [d["name"] for d in inputs if d["default"]] == ["default"]
    text = subprocess.run([sys.executable, "-m", "nsa.cli", "devices"], env=vmic.env(), capture_output=True,
                          text=True, timeout=60).stdout
    assert "--device INDEX" in text and "* [" in text and "default" in text.split("* [")[1].split("\n")[0]


def test_a_laugh_at_the_microphone_is_animated_as_a_laugh(vmic, laugh_wavs, tiny_bank_dir, tmp_path) -> None:
    stats_path = tmp_path / "stats.json"
    live = Live(vmic, "--device", "nsa_mic48", "--backend", "mock", "--model", str(tiny_bank_dir),
                "--duration", "7", "--stats", str(stats_path))
    live.wait_ready()
    time.sleep(1.0)
    assert vmic.play(laugh_wavs[48000], "nsa_mic48").wait(timeout=30) == 0
    code, out, err = live.finish()
    assert code == 0, err[-3000:]
    assert "Traceback" not in err and "torque off" in err
    # the server's first block came 1-2 s after the open: no "watchdog: no new target" for that wait
    assert "watchdog" not in err, err[-2000:]
    stats = json.loads(stats_path.read_text())
    assert stats["stats"]["gate"]["watchdog_trips"] == 0
    actions = [e["action"] for e in stats["events"] if e["model"]]
    assert actions == ["laugh"], (stats["events"], err[-2000:])
    dev = stats["stats"]["input"]
    assert dev["name"] == "nsa_mic48" and dev["samplerate"] == 48000.0 and dev["hostapi"] == "ALSA"
    ring = stats["stats"]["ring"]
    # audio lost on the way in is counted and said; on this path none is expected
    assert (ring["overflows"] == 0) == ("dropped because" not in err), (ring, err[-2000:])
    assert ring["written"] >= 6 * 48000


def test_a_44k_stereo_default_mic_then_unplugged_stops_safely_in_one_line(vmic, laugh_wavs, tiny_bank_dir,
                                                                           tmp_path) -> None:
    """The default input (no --device) on a 44.1 kHz stereo source: the server converts it to
    the model's 48 kHz mono, so the laugh is still a laugh; then the server dies (the USB mic
    pulled): nsa stops within a second, says so, and turns torque off."""
    vmic.set_default("nsa_mic44")
    try:
        live = Live(vmic, "--backend", "mock", "--model", str(tiny_bank_dir), "--duration", "60", "--json")
        live.wait_ready()
        time.sleep(1.0)
        assert vmic.play(laugh_wavs[44100], "nsa_mic44").wait(timeout=30) == 0
        time.sleep(0.5)
        vmic.kill()
        t_kill = time.monotonic()
        code, out, err = live.finish(timeout=30)
        took = time.monotonic() - t_kill
    finally:
        vmic.start()   # a fresh server for any test after this one
    assert code == 1, err[-3000:]
    assert took < 5, f"nsa live took {took:.1f} s to notice the microphone was gone"
    doc = json.loads(out)
    assert doc["stop_reason"].startswith("source lost: audio input") and "stopped delivering" in doc["stop_reason"]
    assert [e["action"] for e in doc["events"] if e["model"]] == ["laugh"], doc["events"]
    assert doc["stats"]["input"]["name"] == "default" and doc["stats"]["input"]["samplerate"] == 48000.0
    assert "Traceback" not in err and "torque off: 18/18 servos confirmed" in err
    nsa_lines = [ln for ln in err.splitlines() if "stopped delivering" in ln]
    assert len(nsa_lines) == 2, err   # the error, and the stop summary
