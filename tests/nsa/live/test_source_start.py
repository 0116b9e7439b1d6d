"""A device that is slow to deliver its first block is not a lost device: a PulseAudio null
sink's monitor delivered its first block 1.1-2.0 s after the stream started (the sink renders
2 s blocks when idle), and `nsa live` stopped at once with "no audio for 1 s (the input stream
stalled)"; a device that never delivers is still reported, in one line."""

from __future__ import annotations

import threading

import numpy as np

from nsa.live import pipeline as pipeline_mod
from nsa.live.config import LiveConfig
from nsa.live.pipeline import LivePipeline
from nsa.live.sources import ArraySource

SR = 48000


class _SlowStart(ArraySource):
    """Real-time feed whose first block comes ``delay_s`` after ``start`` (None: never)."""

    def __init__(self, signal: np.ndarray, delay_s: float | None):
        super().__init__(signal, SR, realtime=True)
        self.delay_s = delay_s

    def start(self) -> None:
        if self.delay_s is None:
            return
        self._thread = threading.Thread(target=lambda: self._stop.wait(self.delay_s) or self._feed_paced(),
                                        daemon=True)
        self._thread.start()


def _pipe(tiny_bank, tiny_retarget, rig):
    from robot.safety import SafetyGate
    from robot.simulated import MockBackend

    mock = MockBackend(rig)
    return LivePipeline(tiny_bank, tiny_retarget, SafetyGate(mock, rig), config=LiveConfig.load()), mock


def test_a_first_block_after_1_5_s_is_not_a_lost_device(tiny_bank, tiny_retarget, rig) -> None:
    pipe, mock = _pipe(tiny_bank, tiny_retarget, rig)
    res = pipe.run(_SlowStart(np.zeros(SR // 2, np.float32), delay_s=1.5), paced=True)
    assert res.stop_reason == "end of input", res.stop_reason
    assert res.frames == 30
    assert not any(mock.torque.values())


def test_a_device_that_never_delivers_is_reported_and_left_safe(tiny_bank, tiny_retarget, rig,
                                                               monkeypatch) -> None:
    monkeypatch.setattr(pipeline_mod, "FIRST_AUDIO_S", 0.4)
    pipe, mock = _pipe(tiny_bank, tiny_retarget, rig)
    res = pipe.run(_SlowStart(np.zeros(SR // 2, np.float32), delay_s=None), paced=True)
    assert res.stop_reason == "source lost: the input delivered no audio in the 0.4 s after it was opened"
    assert res.frames == 0 and not any(mock.torque.values())


class _HeldUp(ArraySource):
    """Real-time feed whose consumer is held up once for ``hold_s`` (the process stopped or
    descheduled) right after a read that found nothing, while the device keeps delivering."""

    def __init__(self, signal: np.ndarray, hold_s: float, ring_seconds: float):
        super().__init__(signal, SR, realtime=True, ring_seconds=ring_seconds)
        self.hold_s = hold_s
        self.held = False

    def read_into(self, out: np.ndarray) -> int:
        if not self.held and self.position_s > 0.3 and self.ring.available == 0:
            self.held = True
            self._stop.wait(self.hold_s)
            return 0
        return super().read_into(out)


def test_a_held_up_process_with_audio_waiting_is_not_a_stalled_device(tiny_bank, tiny_retarget, rig) -> None:
    # (SIGSTOP of `nsa live` for 2.5 s on the PulseAudio device: "no audio for 1 s (the input
    # stream stalled)" with 96000 samples waiting in the ring)
    pipe, mock = _pipe(tiny_bank, tiny_retarget, rig)
    src = _HeldUp(np.zeros(SR * 2, np.float32), hold_s=1.3, ring_seconds=2.0)
    res = pipe.run(src, paced=True)
    assert src.held
    assert res.stop_reason == "end of input", res.stop_reason
    assert res.stats["ring"]["overflows"] == 0 and res.frames == 120


def test_audio_dropped_on_the_way_in_is_reported_in_one_line(tiny_bank, tiny_retarget, rig, caplog) -> None:
    pipe, mock = _pipe(tiny_bank, tiny_retarget, rig)
    src = _HeldUp(np.zeros(SR * 2, np.float32), hold_s=1.3, ring_seconds=0.5)
    with caplog.at_level("WARNING", logger="nsa.live.pipeline"):
        res = pipe.run(src, paced=True)
    ring = res.stats["ring"]
    assert ring["overflows"] > 0
    lines = [r.getMessage() for r in caplog.records if "dropped" in r.getMessage()]
    assert lines == [f"audio input: {ring['overflows']} blocks ({ring['dropped_samples'] / SR:.2f} s of audio) "
                     "dropped because the frame loop fell behind the device (ring full)"]
    assert not any(mock.torque.values())
