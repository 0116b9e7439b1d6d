"""The live pipeline on a fake source with a mock backend: runs to the end within the limits,
animates events and rests between them, and stops safely (torque off, partial recording
saved) on a backend fault, Ctrl-C and a lost audio device."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from nsa.live.config import LiveConfig
from nsa.live.motion import Blend, IdleMotion
from nsa.live.pipeline import LivePipeline
from nsa.live.sources import ArraySource
from nsa.live.streams import mixed_stream

SR, FPS = 48000, 60


@pytest.fixture
def stream(rng, corpus_clips):
    clips = [("laugh", corpus_clips["laugh"]), ("sneeze", corpus_clips["sneeze"])]
    return mixed_stream(clips, SR, rng, total_s=14.0, speech_fraction=0.0, gap_s=(1.5, 2.5))


def _session(tiny_bank, tiny_retarget, rig, **cfg):
    """The pipeline on `--backend mock` as the CLI builds it: mock and gate on a frame clock."""
    from nsa.cli import build_gate

    gate, clock = build_gate("mock", rig)
    pipe = LivePipeline(tiny_bank, tiny_retarget, gate, config=LiveConfig.load(**cfg), frame_clock=clock)
    return pipe, gate.backend, gate


def _check_limits(mock, rig) -> np.ndarray:
    names = rig.servo_names
    q = np.array([[w.targets[n] for n in names] for w in mock.writes])
    lo = np.array([s.min for s in rig.servos])
    hi = np.array([s.max for s in rig.servos])
    vmax = np.array([s.max_speed for s in rig.servos])
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9), "a command left the joint limits"
    # per the real time between writes (the output thread may send faster than the frame rate)
    dt = np.diff([w.time for w in mock.writes])
    moved = np.abs(np.diff(q, axis=0)).max(axis=1) > 0
    assert np.all(dt[moved] > 0), "two different commands at one instant"
    speed = np.abs(np.diff(q, axis=0))[moved] / dt[moved, None]
    assert np.all(speed <= vmax * (1 + 1e-6)), f"speed cap exceeded: {np.max(speed / vmax):.3f} x cap"
    return q


def test_runs_to_end_within_limits_and_animates_events(tiny_bank, tiny_retarget, rig, stream, tmp_path) -> None:
    sig, placed = stream
    pipe, mock, gate = _session(tiny_bank, tiny_retarget, rig)
    pipe.warm_up()
    res = pipe.run(ArraySource(sig, SR), stats_path=tmp_path / "stats.json")
    assert res.stop_reason == "end of input"
    assert res.frames == len(sig) * FPS // SR
    q = _check_limits(mock, rig)
    assert not any(mock.torque.values()), "torque left on after the session"
    # every placed clip raised an event that was animated with a model of some action
    assert len(res.events) == len(placed), (res.events, placed)
    for ev, p in zip(res.events, placed):
        # A sneeze's soft inhale (about 6 dB above this stream's noise) is near the 8 dB onset
        # threshold, so its event may start at the explosive part, up to ~0.35 s later.
        assert -0.05 < ev["onset_s"] - p.start_s < (0.1 if p.label == "laugh" else 0.45), (ev, p)
        assert ev["model"] is not None
    # the face moves during events and rests (near neutral, idle aside) between them
    neutral = np.array([s.neutral for s in rig.servos])
    jaw = rig.servo_names.index("jaw")
    in_event = np.zeros(len(q), dtype=bool)
    for ev in res.events:
        in_event[int(ev["onset_s"] * FPS):int((ev["offset_s"] or res.frames / FPS) * FPS)] = True
    dev = np.abs(q - neutral).max(axis=1)
    assert dev[in_event].max() > 0.05
    rest = ~in_event
    rest[:30] = False
    assert np.abs(q[rest, jaw] - neutral[jaw]).max() < 0.05 + 0.02   # breathing amplitude + blend tail
    stats = json.loads((tmp_path / "stats.json").read_text())
    lat = stats["stats"]["latency"]["arrival_to_command"]
    assert lat["count"] == res.frames and lat["p50_ms"] > 0
    assert stats["stats"]["ring"]["overflows"] == 0


def test_backend_fault_stops_safely_and_saves_partial_recording(tiny_bank, tiny_retarget, rig, stream, tmp_path) -> None:
    sig, _ = stream
    pipe, mock, gate = _session(tiny_bank, tiny_retarget, rig)

    class Overheats(ArraySource):
        def read_into(self, out):
            if self.position_s > 3.0 and not mock._faults:
                mock.inject("overheating", "jaw")
            return super().read_into(out)

    res = pipe.run(Overheats(sig, SR), record=tmp_path / "rec")
    assert res.stop_reason.startswith("backend fault"), res.stop_reason
    assert "jaw" in res.stop_reason or "overheat" in res.stop_reason.lower()
    assert not any(mock.torque.values())
    assert 2.9 < res.frames / FPS < 3.5
    with open(tmp_path / "rec" / "servos.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["time_s", *rig.servo_names]
    assert len(rows) - 1 == res.frames
    import soundfile as sf

    info = sf.info(str(tmp_path / "rec" / "audio.wav"))
    assert info.samplerate == SR and abs(info.duration - res.frames / FPS) < 0.05
    _check_limits(mock, rig)


def test_ctrl_c_stops_safely(tiny_bank, tiny_retarget, rig, stream, tmp_path) -> None:
    sig, _ = stream
    pipe, mock, gate = _session(tiny_bank, tiny_retarget, rig)

    class Interrupted(ArraySource):
        def read_into(self, out):
            if self.position_s > 2.0:
                raise KeyboardInterrupt
            return super().read_into(out)

    res = pipe.run(Interrupted(sig, SR), record=tmp_path / "rec")
    assert res.stop_reason == "interrupted"
    assert not any(mock.torque.values())
    assert (tmp_path / "rec" / "session.json").is_file()
    assert abs(res.frames / FPS - 2.0) < 0.1


def test_lost_device_stops_safely(tiny_bank, tiny_retarget, rig, stream) -> None:
    sig, _ = stream
    pipe, mock, gate = _session(tiny_bank, tiny_retarget, rig)
    res = pipe.run(ArraySource(sig, SR, lose_after_s=1.5))
    assert res.stop_reason.startswith("source lost")
    assert not any(mock.torque.values())


def test_duration_limit(tiny_bank, tiny_retarget, rig, stream) -> None:
    sig, _ = stream
    pipe, mock, gate = _session(tiny_bank, tiny_retarget, rig)
    res = pipe.run(ArraySource(sig, SR), duration_s=1.0)
    assert res.stop_reason == "duration" and res.frames == FPS


def test_blend_is_continuous_and_arrives() -> None:
    b = Blend(2)
    b.start(np.array([0.0, 1.0]), 10)
    target = np.array([1.0, 0.0])
    outs = [b.apply(target).copy() for _ in range(12)]
    assert np.abs(outs[0] - [0.0, 1.0]).max() < 0.05          # no jump at the start
    assert np.max(np.abs(np.diff(outs, axis=0))) < 0.2          # spread over the frames
    np.testing.assert_allclose(outs[9], target)
    np.testing.assert_allclose(outs[-1], target)


def test_idle_motion_blinks_and_breathes(rig) -> None:
    cfg = LiveConfig.load()
    neutral = np.array([s.neutral for s in rig.servos])
    idle = IdleMotion(rig.servo_names, neutral, cfg, FPS)
    poses = np.array([idle.pose(t).copy() for t in range(20 * FPS)])
    lid = rig.servo_names.index("lid_l")
    jaw = rig.servo_names.index("jaw")
    blinks = np.sum(np.diff((poses[:, lid] > neutral[lid] + 0.3).astype(int)) == 1)
    assert 20 / cfg.blink_every_s[1] - 1 <= blinks <= 20 / cfg.blink_every_s[0] + 1
    assert poses[:, jaw].max() - poses[:, jaw].min() == pytest.approx(cfg.breath["jaw"], rel=0.05)
    assert np.all(poses >= np.array([s.min for s in rig.servos]))
    assert np.all(poses <= np.array([s.max for s in rig.servos]))
    # Idle motion is designed inside the servos' caps: the gate should never have to clip it.
    speed = np.abs(np.diff(poses, axis=0)).max(axis=0) * FPS
    caps = np.array([s.max_speed for s in rig.servos])
    assert np.all(speed <= caps), dict(zip(rig.servo_names, speed.round(2)))
    off = IdleMotion(rig.servo_names, neutral, LiveConfig.load(idle=False), FPS)
    np.testing.assert_array_equal(off.pose(123), neutral)


def test_bad_live_config(tmp_path) -> None:
    from nsa.errors import InputError

    p = tmp_path / "live.toml"
    p.write_text("[detect]\nbogus = 1\n")
    with pytest.raises(InputError, match="detect"):
        LiveConfig.load(p)
    p.write_text("[synth]\nlag = -2\n")
    with pytest.raises(InputError, match="lag"):
        LiveConfig.load(p)


def test_paced_run_selects_on_the_worker_without_stalling(tiny_bank, tiny_retarget, rig, corpus_clips) -> None:
    """Real time (file source paced like a microphone, real clocks): the event is animated,
    selection ran on the worker thread, the ring never overflowed."""
    from robot.safety import SafetyGate
    from robot.simulated import MockBackend

    rng = np.random.default_rng(3)
    x = corpus_clips["laugh"][: int(2.0 * SR)]
    sig = np.concatenate([rng.normal(0, 1e-3, SR // 2), x * (0.5 / np.abs(x).max()),
                          rng.normal(0, 1e-3, int(1.5 * SR))]).astype(np.float32)
    mock, gate = _real_time_gate(rig)
    pipe = LivePipeline(tiny_bank, tiny_retarget, gate, config=LiveConfig.load())
    pipe.warm_up()
    res = pipe.run(ArraySource(sig, SR, realtime=True), paced=True)
    assert res.stop_reason == "end of input"
    assert res.events and res.events[0]["model"] is not None
    provisional, choice = res.events[0]["choices"][:2]
    assert provisional["applied_at_s"] == provisional["at_s"]  # in line, on the frame it was due
    assert choice["applied_at_s"] > choice["at_s"]            # applied after the worker finished
    assert res.stats["ring"]["overflows"] == 0
    assert res.frames == len(sig) * FPS // SR and res.stats["timer"]["cycles"] >= res.frames
    _check_limits(mock, rig)
    assert not any(mock.torque.values())


class _StalledSource(ArraySource):
    """A device that stops delivering after 0.5 s yet never reports an error (as a USB microphone
    can while PortAudio still calls its stream active)."""

    def check(self) -> None:
        pass

    @property
    def finished(self) -> bool:
        return False


def test_a_stalled_stream_eases_to_neutral_then_stops_safely(tiny_bank, tiny_retarget, rig, stream) -> None:
    from robot.safety import SafetyGate
    from robot.simulated import MockBackend

    sig, _ = stream
    mock = MockBackend(rig)
    gate = SafetyGate(mock, rig)
    pipe = LivePipeline(tiny_bank, tiny_retarget, gate, config=LiveConfig.load())
    res = pipe.run(_StalledSource(sig, SR, realtime=True, lose_after_s=0.5), paced=True)
    assert res.stop_reason.startswith("source lost") and "stalled" in res.stop_reason
    assert gate.stats.watchdog_trips >= 1, "the watchdog never ran while no audio arrived"
    assert not any(mock.torque.values())


class _SharedInstant:
    """The gate's clock, also read by the mock when it records a write: each write is stamped
    with the instant the gate computed its rate caps at, so speeds per write time are exact."""

    def __init__(self) -> None:
        import time

        self._now = time.monotonic
        self.last = self._now()

    def gate_clock(self) -> float:
        self.last = self._now()
        return self.last

    def mock_clock(self) -> float:
        return self.last


def _real_time_gate(rig):
    from robot.safety import SafetyGate
    from robot.simulated import MockBackend

    t = _SharedInstant()
    mock = MockBackend(rig, clock=t.mock_clock)
    return mock, SafetyGate(mock, rig, clock=t.gate_clock)


def _first_motion(q: np.ndarray, onset: int, face: np.ndarray, rad: float = 0.02) -> int:
    """Frames from ``onset`` to the first command that moves a face servo ``rad`` from its pose then."""
    dev = np.abs(q[onset:, face] - q[onset, face]).max(axis=1)
    return int(np.flatnonzero(dev >= rad)[0])


def test_onset_gesture_moves_the_face_sooner_and_hands_over_to_the_synthesis(
        tiny_bank, tiny_retarget, rig, stream) -> None:
    """With a provisional choice the face moves within a few frames of the detector's decision
    (the gesture), instead of after first_s + the lag; once the lag has produced motion, the
    synthesised frames drive the face as without the gesture."""
    sig, _ = stream
    face = np.array([any(p in n for p in ("jaw", "lip", "corner", "brow")) for n in rig.servo_names])
    runs = {}
    for prov in (0.0, 0.03):
        pipe, mock, _ = _session(tiny_bank, tiny_retarget, rig, provisional_s=prov, idle=False)
        pipe.warm_up()
        res = pipe.run(ArraySource(sig, SR))
        runs[prov] = (res, _check_limits(mock, rig))
    (res0, q0), (res1, q1) = runs[0.0], runs[0.03]
    assert [e["onset_s"] for e in res0.events] == [e["onset_s"] for e in res1.events]
    attack = pipe.detector.attack
    for e0, e1 in zip(res0.events, res1.events):
        onset = int(round(e0["onset_s"] * FPS))
        late, soon = _first_motion(q0, onset, face), _first_motion(q1, onset, face)
        assert soon <= attack + 3 < late, (soon, late)
        assert e1["choices"][0]["at_s"] == pytest.approx(e1["onset_s"] + 2 / FPS)
        # the model chosen at first_s is the same either way: the gesture changes no decision
        assert [c["model"] for c in e0["choices"]] == [c["model"] for c in e1["choices"][1:]]


class _CheckedStart(ArraySource):
    """Records whether the servos were connected (torque on) when the audio started."""

    def __init__(self, *a, gate=None, **k):
        super().__init__(*a, **k)
        self.gate = gate
        self.gate_mode_at_start = None

    def start(self) -> None:
        self.gate_mode_at_start = self.gate.mode
        super().start()


def test_paced_run_drives_the_gate_from_the_output_thread(tiny_bank, tiny_retarget, rig, corpus_clips) -> None:
    """Real time: the servos are connected before the audio starts; the output thread sends every
    command through the gate, faster than the frame rate, within the caps per real dt."""
    x = corpus_clips["laugh"][: int(1.5 * SR)]
    sig = np.concatenate([np.zeros(SR // 2), x * (0.5 / np.abs(x).max()), np.zeros(SR // 2)]).astype(np.float32)
    sig += np.random.default_rng(5).normal(0, 1e-3, len(sig)).astype(np.float32)
    mock, gate = _real_time_gate(rig)
    pipe = LivePipeline(tiny_bank, tiny_retarget, gate, config=LiveConfig.load(output_hz=120.0))
    pipe.warm_up()
    src = _CheckedStart(sig, SR, realtime=True, gate=gate)
    res = pipe.run(src, paced=True)
    assert res.stop_reason == "end of input"
    assert src.gate_mode_at_start == "running"
    out = res.stats["output"]
    assert out["sends"] == len(mock.writes) > 1.5 * res.frames
    assert out["sends"] == out["send_interval"]["count"] + 1
    _check_limits(mock, rig)
    assert not any(mock.torque.values())


def test_an_event_far_outside_the_models_audio_falls_back_to_state_means_and_says_so(
        tiny_bank, tiny_retarget, rig, stream, rng) -> None:
    """Issue 9 item 7 live, as replay does it: per event the fraction of frames outside the
    animating model's audio, and above OOD_FALLBACK_FRACTION the state-means fallback; the
    event record says which rendered it. A corpus voice is synthesised; a steady whistle (a
    sound no take of the bank has) animates through the fallback, within the limits."""
    from nsa.hmm.synth import OOD_FALLBACK_FRACTION

    sig, _ = stream
    pipe, mock, _ = _session(tiny_bank, tiny_retarget, rig)
    pipe.warm_up()
    voice = pipe.run(ArraySource(sig, SR)).events
    assert voice and all(ev["synthesis"] == "avhmm+" for ev in voice if ev["model"] is not None)
    assert all(ev["ood_fraction"] <= OOD_FALLBACK_FRACTION for ev in voice if ev["model"] is not None)
    t = np.arange(int(2.0 * SR)) / SR
    whistle = (0.3 * np.sin(2 * np.pi * 2500 * t) * np.minimum(1, np.minimum(t, t[-1] - t) / 0.05))
    noise = rng.normal(0, 1e-3, SR)
    clip = np.concatenate([noise, whistle, noise, noise]).astype(np.float32)
    pipe, mock, _ = _session(tiny_bank, tiny_retarget, rig)
    pipe.warm_up()
    events = pipe.run(ArraySource(clip, SR)).events
    animated = [ev for ev in events if ev["model"] is not None]
    print("whistle events:", [(ev["onset_s"], ev["model"], ev["ood_fraction"], ev["synthesis"]) for ev in events])
    assert animated, events
    assert all(ev["synthesis"] == "fallback:state_means" and ev["ood_fraction"] > OOD_FALLBACK_FRACTION
               for ev in animated)
    assert all(ev["choices"][-1]["ood_fraction"] == ev["ood_fraction"] for ev in animated)
    _check_limits(mock, rig)
    assert not any(mock.torque.values())
