"""Replay is alive between events as live is: its quiet frames (silence, ``other``, the events'
fade windows) get live's idle motion (``nsa.live.motion.IdleMotion``, config/live.toml
``[idle]``, one seeded generator), added in servo space after the retarget
(``nsa.live.replay.add_idle``); the face file (markers.c3d) stays the synthesis.

- ten seconds of digital silence replay as breathing and blinks within every limit and cap, not
  as an event (``events`` empty, nothing animated), the markers file neutral;
- the idle is live's own: on the same silence, replay's idle offsets are exactly the servo
  commands a live session sends minus its neutral (the same blink frames);
- a four-action clip: every event's JSON field as with the idle off, and every servo frame
  inside an event (weight 1, outside the fade windows) bit-identical;
- the same clip twice gives the same trajectory; ``[idle] enabled = false`` gives the old one;
- on the real Dynamixel SDK and the simulated Protocol 2.0 chain the gate never clips an idle
  blink (velocity and acceleration clips counted: 0)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import nsa.live.replay as replay_mod
from nsa.cli import build_gate
from nsa.io.audio import save_audio
from nsa.io.mocap import read_c3d
from nsa.live.config import LiveConfig
from nsa.live.pipeline import LivePipeline, bank_neutral_face
from nsa.live.replay import event_weights, replay
from nsa.live.sources import ArraySource
from nsa.live.streams import mixed_stream
from nsa.motion.plan import Caps

SR = 48000
FPS = 60


@pytest.fixture(scope="module")
def silence(tmp_path_factory):
    return save_audio(tmp_path_factory.mktemp("idle") / "silence.wav", np.zeros(10 * SR, dtype=np.float32), SR)


def _replay(clip, bank, retarget, rig, out, monkeypatch, *, idle: LiveConfig | None, caps: bool = False):
    """One replay on the mock backend: (summary, the trajectory it planned to send)."""
    kept = {}
    write = replay_mod.write_servo_csv

    def keep(path, names, q, fps):
        kept.setdefault(path.name, np.array(q))
        return write(path, names, q, fps)

    monkeypatch.setattr(replay_mod, "write_servo_csv", keep)
    gate, clock = build_gate("mock", rig)
    s = replay(clip, bank, retarget, gate, out, paced=False, frame_clock=clock, idle=idle,
               caps=Caps.from_servos(rig.servos) if caps else None)
    return s, kept["servos.csv"]


def test_silence_replays_as_breathing_and_blinks_within_limits(tiny_bank, tiny_retarget, rig, silence,
                                                               tmp_path, monkeypatch) -> None:
    s, q = _replay(silence, tiny_bank, tiny_retarget, rig, tmp_path / "out", monkeypatch, idle=LiveConfig.load(),
                   caps=True)
    print(s["idle"], s["gate"]["clips_by_kind"])
    assert s["events"] == [] and s["action"] == "none" and s["model"] is None   # not an event
    assert s["idle"] == {"enabled": True, "frames": s["frames"], "blinks": s["idle"]["blinks"]}
    assert s["idle"]["blinks"] >= 2   # one every 2.5-6 s
    names = rig.servo_names
    lid, jaw, pitch = (names.index(n) for n in ("lid_l", "jaw", "neck_pitch"))
    neutral = np.array([sv.neutral for sv in rig.servos])
    # not a frozen face: the lids close a good part of the way (planned within 0.4 of the caps,
    # as live's follower), the jaw and neck sway with the breath
    assert q[:, lid].max() > neutral[lid] + 0.4
    assert np.ptp(q[:, jaw]) > 0.01 and np.ptp(q[:, pitch]) > 0.005
    lo, hi = np.array([sv.min for sv in rig.servos]), np.array([sv.max for sv in rig.servos])
    assert ((q >= lo) & (q <= hi)).all() and s["limit_violations"] == 0
    vmax = np.array([sv.max_speed for sv in rig.servos])
    assert (np.abs(np.diff(q, axis=0)) * FPS <= vmax).all()
    assert s["max_abs_sent_minus_target_rad"] < 1e-9   # the gate sent the plan as it was
    kinds = s["gate"]["clips_by_kind"]
    assert kinds["velocity"] == 0 and kinds["acceleration"] == 0, kinds
    # the face file stays the synthesis: neutral throughout
    m = read_c3d(s["files"]["markers"]).points
    np.testing.assert_allclose(m, np.broadcast_to(bank_neutral_face(tiny_bank), m.shape), atol=1e-3)


def test_the_idle_is_lives_own_on_the_same_silence(tiny_bank, tiny_retarget, rig, silence, tmp_path,
                                                   monkeypatch) -> None:
    cfg = LiveConfig.load(seed=3)
    _, still = _replay(silence, tiny_bank, tiny_retarget, rig, tmp_path / "a", monkeypatch, idle=None)
    _, q = _replay(silence, tiny_bank, tiny_retarget, rig, tmp_path / "b", monkeypatch, idle=cfg)
    gate, clock = build_gate("mock", rig)
    pipe = LivePipeline(tiny_bank, tiny_retarget, gate, config=cfg, frame_clock=clock)
    res = pipe.run(ArraySource(np.zeros(10 * SR, dtype=np.float32), SR))
    live = np.array([[w.targets[n] for n in rig.servo_names] for w in gate.backend.writes])
    assert res.events == [] and len(live) == len(q)
    np.testing.assert_allclose(q - still, live - pipe.neutral, atol=1e-12)
    lid = rig.servo_names.index("lid_l")
    assert (live[:, lid] > pipe.neutral[lid] + 0.1).any()   # it did blink


def test_four_actions_keep_their_events_and_event_frames(tiny_bank, tiny_retarget, rig, corpus_clips, rng,
                                                         tmp_path, monkeypatch) -> None:
    clips = [(a, corpus_clips[a]) for a in ("laugh", "sneeze", "cry", "yawn")]
    sig, placed = mixed_stream(clips, SR, rng, total_s=22.0, speech_fraction=0.0, gap_s=(1.5, 2.5))
    clip = save_audio(tmp_path / "four.wav", sig, SR)
    off, q0 = _replay(clip, tiny_bank, tiny_retarget, rig, tmp_path / "off", monkeypatch, idle=None)
    on, q1 = _replay(clip, tiny_bank, tiny_retarget, rig, tmp_path / "on", monkeypatch, idle=LiveConfig.load())
    assert len(on["events"]) == len(placed) and all(e["animated"] for e in on["events"])
    assert json.dumps(on["events"], sort_keys=True) == json.dumps(off["events"], sort_keys=True)
    for k in ("action", "model", "confidence", "probs", "models", "frames", "capped_frames"):
        assert on[k] == off[k], k
    w = event_weights(on["events"], FPS, len(q1))
    inside = w == 1.0
    assert inside.sum() > 0.3 * len(w)
    assert np.array_equal(q1[inside], q0[inside])   # bit for bit outside the fade windows
    assert not np.array_equal(q1[w == 0.0], q0[w == 0.0])   # alive between them
    assert on["idle"]["frames"] == int((w < 1.0).sum()) and off["idle"]["enabled"] is False
    # the cross-fade: no idle step into or out of an event beyond the idle's own and the fade's
    step = np.abs(np.diff(q1 - q0, axis=0)).max(axis=0)
    lid = rig.servo_names.index("lid_l")
    assert step[lid] <= 0.8 / replay_mod._FADE + 0.8 * np.pi / (0.5 * FPS) + 1e-9


def test_the_same_clip_twice_is_the_same_motion_and_enabled_false_is_the_old(tiny_bank, tiny_retarget, rig,
                                                                             silence, tmp_path,
                                                                             monkeypatch) -> None:
    cfg = LiveConfig.load()
    _, a = _replay(silence, tiny_bank, tiny_retarget, rig, tmp_path / "a", monkeypatch, idle=cfg, caps=True)
    _, b = _replay(silence, tiny_bank, tiny_retarget, rig, tmp_path / "b", monkeypatch, idle=cfg, caps=True)
    assert np.array_equal(a, b)
    _, old = _replay(silence, tiny_bank, tiny_retarget, rig, tmp_path / "c", monkeypatch, idle=None, caps=True)
    s, still = _replay(silence, tiny_bank, tiny_retarget, rig, tmp_path / "d", monkeypatch,
                       idle=dataclasses.replace(cfg, idle=False), caps=True)
    assert np.array_equal(still, old) and s["idle"] == {"enabled": False, "frames": 0, "blinks": 0}


class ChainFrames:
    """A replay's frame clock on the simulated chain's virtual time: each frame starts one period
    after the one before, or when the last one's bus time ends if that is later."""

    def __init__(self, chain, fps: float):
        self.chain, self.dt, self.t = chain, 1.0 / fps, chain.now

    def __call__(self) -> float:
        return self.chain.now

    def advance(self, dt: float | None = None) -> None:
        self.t = max(self.t + (self.dt if dt is None else dt), self.chain.now)
        self.chain.advance_to(self.t)


def test_the_gate_never_clips_an_idle_blink_on_the_real_sdk(tiny_bank, silence, rig, tmp_path) -> None:
    """Ten seconds of idle through the real Dynamixel SDK (its PacketHandler and group reads and
    writes) on the simulated Protocol 2.0 chain, on the chain's virtual clock. It ran in real
    time over a pty until session 28, and failed 8 of 12 runs beside two CPU hogs: the pty's tty
    worker (a kernel thread at normal priority) handed the chain 100+ ms of packets late, the
    simulated servos' Bus Watchdogs fired (an eyelid stopped at the top of a blink for 2.5 s,
    robot/dynamixel/backend.py now finds such a stop within a check period), and the gate
    brought them back from where they had stopped under its caps: clips it counts as it must. A
    real servo does not hear its packets late because the host is loaded; here time is exact."""
    from nsa.cli import _live_retarget
    from robot.dynamixel.backend import DynamixelBackend
    from robot.safety import SafetyGate
    from robot.simulated.chain import SimChain
    from robot.simulated.fakeport import FakePortHandler

    # the idle as it comes, and planned within the caps first as `nsa replay` does
    for caps in (None, Caps.from_servos(rig.servos)):
        chain = SimChain.from_rig(rig)
        backend = DynamixelBackend(rig, port_handler=FakePortHandler(chain, latency_ms=1.0),
                                   clock=lambda: chain.now)
        gate = SafetyGate(backend, rig, clock=lambda: chain.now,
                          sleep=lambda dt: chain.advance_to(chain.now + dt))
        s = replay(silence, tiny_bank, _live_retarget(tiny_bank, rig), gate, tmp_path / f"out{caps is None}",
                   paced=False, frame_clock=ChainFrames(chain, rig.frame_rate), idle=LiveConfig.load(), caps=caps)
        print(s["idle"], s["gate"]["clips_by_kind"], backend.watchdog_recoveries)
        assert s["events"] == [] and s["stop_reason"] == "end of clip" and s["idle"]["blinks"] >= 2
        assert s["frames_played"] == 10 * rig.frame_rate and backend.watchdog_recoveries == []
        kinds = s["gate"]["clips_by_kind"]
        assert kinds["velocity"] == 0 and kinds["acceleration"] == 0, (caps is None, kinds)
        assert s["limit_violations"] == 0 and s["gate"]["faults"] == []
        assert all(not chain.servo(sv.id).torque for sv in rig.servos)


def _onsets(x: np.ndarray) -> set[int]:
    return {int(i) + 1 for i in np.flatnonzero(np.diff((x > 0).astype(int)) == 1)}


@pytest.mark.parametrize("rest", ["idle", "zero"])
def test_the_stream_in_replay_blinks_with_the_head(tracks_bank, rest, tmp_path, monkeypatch) -> None:
    """A tracks model's stream in replay (``--live-link-udp``, ``--vmc-udp``): "idle" blinks the
    avatar on the frames the lid servo starts each blink and sways jawOpen, event frames as
    tracks.csv; "zero" is tracks.csv throughout; tracks.csv itself stays the synthesis."""
    from nsa.cli import _live_retarget
    from nsa.hmm.bank import Bank
    from nsa.io.audio import load_audio
    from nsa.io.mocap import read_tracks
    from tests.nsa.live.test_live_link_stream import RIG
    from tests.nsa.live.test_stream_idle import Kept

    corpus, bank_dir = tracks_bank
    x = load_audio(corpus / "audio" / "P01_laugh_02.wav", sr=SR).samples
    quiet = np.random.default_rng(8)
    clip = save_audio(tmp_path / "laugh.wav", np.concatenate(
        [quiet.normal(0, 1e-3, 7 * SR), x / np.abs(x).max() * 0.5, quiet.normal(0, 1e-3, 7 * SR)]).astype(np.float32),
        SR)
    bank = Bank.load(bank_dir)
    sink = Kept(rest)
    kept = {}
    write = replay_mod.write_servo_csv
    monkeypatch.setattr(replay_mod, "write_servo_csv",
                        lambda p, n, q, fps: (kept.setdefault(p.name, np.array(q)), write(p, n, q, fps))[1])
    gate, clock = build_gate("mock", RIG)
    s = replay(clip, bank, _live_retarget(bank, RIG), gate, tmp_path / "out", paced=False, frame_clock=clock,
               stream=sink, idle=LiveConfig.load())
    q = kept["servos.csv"]
    sent = np.array([v for _, v in sink.frames])
    tracks = read_tracks(s["files"]["tracks"])
    ch = list(tracks.names)
    assert len(sent) == len(q) == s["frames_played"] and any(e["animated"] for e in s["events"])
    w = event_weights(s["events"], FPS, len(q))
    np.testing.assert_allclose(sent[w == 1.0], tracks.values[w == 1.0], atol=1e-5)   # events as synthesised
    assert tracks.values[w == 0.0, ch.index("eyeBlinkLeft")].max() == 0.0   # the file: no idle
    blink = sent[:, ch.index("eyeBlinkLeft")]
    print(rest, s["idle"], s["stream"])
    assert s["stream"]["rest_frames"] == int((w == 0.0).sum())
    if rest == "zero":
        np.testing.assert_allclose(sent, tracks.values, atol=1e-5)
        assert s["stream"]["idle_blinks"] == 0
        return
    lid = RIG.servo_names.index("lid_l")
    still = w == 0.0
    head = np.where(q[:, lid] > RIG.servo("lid_l").neutral + 1e-3, 1.0, 0.0)
    avatar = _onsets(np.where(still, blink, 0.0))
    assert len(avatar) >= 2 and avatar == _onsets(np.where(still, head, 0.0))
    assert blink.max() > 0.99 and sent.min() >= 0.0 and sent.max() <= 1.0 + 1e-9
    assert 0.03 < sent[still, ch.index("jawOpen")].max() <= 0.0375 + 1e-9
    assert s["stream"]["idle_blinks"] == s["idle"]["blinks"] >= 2


def test_other_gets_the_idle_and_an_animated_event_keeps_its_frames(rig) -> None:
    """``event_weights``/``add_idle`` on their own: an ``other`` event is quiet (the idle alone), an
    animated one keeps its frames bit for bit inside its fade windows and cross-fades the idle
    linearly over them; the idle's poses are asked for the quiet frames only, in order."""
    from nsa.live.replay import _FADE, add_idle

    events = [{"start_s": 1.0, "end_s": 2.0, "animated": False}, {"start_s": 3.0, "end_s": 4.0, "animated": True}]
    w = event_weights(events, FPS, 5 * FPS)
    assert (w[:3 * FPS] == 0.0).all() and (w[3 * FPS + _FADE - 1:4 * FPS - _FADE + 1] == 1.0).all()
    np.testing.assert_allclose(w[3 * FPS:3 * FPS + _FADE], np.arange(1, _FADE + 1) / _FADE)

    class Seen:   # an IdleMotion that records the frames asked and moves every servo by 1
        neutral = np.zeros(len(rig.servo_names))

        def __init__(self) -> None:
            self.asked: list[int] = []

        def pose(self, t: int) -> np.ndarray:
            self.asked.append(t)
            return self.neutral + 1.0

        def levels(self, t: int) -> tuple[float, float]:
            return 0.0, float(t % 100 < 10)

    rng = np.random.default_rng(1)
    q0 = rng.normal(size=(len(w), len(rig.servo_names)))
    q = q0.copy()
    seen = Seen()
    got = add_idle(q, w, seen)   # type: ignore[arg-type]
    assert seen.asked == [int(t) for t in np.flatnonzero(w < 1.0)]
    assert np.array_equal(q[w == 1.0], q0[w == 1.0])
    np.testing.assert_allclose(q - q0, np.broadcast_to((1.0 - w)[:, None], q.shape), atol=1e-12)
    assert got == {"frames": int((w < 1.0).sum()), "blinks": 2}   # at 0 and 100; 200 is inside the event


def test_replay_cli_idles_by_default_and_its_config_can_still_the_head(tiny_bank_dir, silence, rig, tmp_path,
                                                                       capsys) -> None:
    """``nsa replay`` reads config/live.toml's ``[idle]`` (``--config FILE``: another live settings
    file, as ``nsa live --config``); ``enabled = false`` rests at the neutral face as before."""
    from nsa.cli import main
    from nsa.io.servocsv import read_servo_csv
    from nsa.live.config import LIVE_CONFIG

    still = tmp_path / "still.toml"
    text = LIVE_CONFIG.read_text()
    assert text.count("[idle]\n") == 1 and "\nenabled = true\n" in text.split("[idle]\n")[1]
    head, idle = text.split("[idle]\n")
    still.write_text(head + "[idle]\n" + idle.replace("\nenabled = true\n", "\nenabled = false\n", 1))
    jaw = rig.servo_names.index("jaw")
    neutral = [sv.neutral for sv in rig.servos]
    got = {}
    for name, extra in (("default", []), ("still", ["--config", str(still)])):
        out = tmp_path / name
        assert main(["-q", "replay", str(silence), "--backend", "mock", "--fast", "--model", str(tiny_bank_dir),
                     "--out", str(out), "--json", *extra]) == 0
        s = json.loads(capsys.readouterr().out)
        q = read_servo_csv(s["files"]["servos"], rig.servo_names, neutral)[0]
        got[name] = (s, np.ptp(q[:, jaw]))
    print({k: (v[0]["idle"], v[1]) for k, v in got.items()})
    assert got["default"][0]["idle"]["enabled"] and got["default"][0]["idle"]["blinks"] >= 2
    assert got["default"][1] > 0.01
    assert got["still"][0]["idle"] == {"enabled": False, "frames": 0, "blinks": 0} and got["still"][1] == 0.0


def test_replay_json_says_when_the_servos_stopped_themselves(tiny_bank, silence, rig, tmp_path) -> None:
    """Every servo's Bus Watchdog fires five seconds into a replay on the real SDK (the host kept
    sending: a loaded pty does this); the backend's check finds them and the head plays on. Until
    session 29 that was a log warning only: nothing in the JSON said why the face had frozen.
    Now the gate's counts say how many times, when, which servos and the cause."""
    from nsa.cli import _live_retarget
    from nsa.io.jsonable import json_default
    from robot.config import WATCHDOG_CHECK_HZ
    from robot.dynamixel.backend import DynamixelBackend
    from robot.safety import SafetyGate
    from robot.simulated.chain import SimChain
    from robot.simulated.fakeport import FakePortHandler

    chain = SimChain.from_rig(rig)
    backend = DynamixelBackend(rig, port_handler=FakePortHandler(chain, latency_ms=1.0), clock=lambda: chain.now)
    gate = SafetyGate(backend, rig, clock=lambda: chain.now, sleep=lambda dt: chain.advance_to(chain.now + dt))
    frames = ChainFrames(chain, rig.frame_rate)
    t_fire: list[float] = []
    advance = frames.advance

    def advance_and_fire(dt=None) -> None:
        advance(dt)
        if not t_fire and chain.now - frames_start[0] >= 5.0:
            chain.fire_watchdogs()
            t_fire.append(chain.now)
    frames.advance = advance_and_fire
    frames_start = [chain.now]
    s = replay(silence, tiny_bank, _live_retarget(tiny_bank, rig), gate, tmp_path / "out", paced=False,
               frame_clock=frames, idle=LiveConfig.load(), caps=Caps.from_servos(rig.servos))
    g = json.loads(json.dumps(s, default=json_default))["gate"]
    print(g["bus_watchdog_recoveries"], g["bus_watchdog_stops"], t_fire)
    assert s["stop_reason"] == "end of clip" and s["frames_played"] == 10 * rig.frame_rate
    assert g["bus_watchdog_recoveries"] == 1 and g["faults"] == []
    (stop,) = g["bus_watchdog_stops"]
    assert stop["cause"] == "check" and stop["servos"] == list(rig.servo_names)
    assert stop["host_silent_ms"] < 0.8 * rig.safety.bus_watchdog_ms
    # found within one check period (and two frames) of the stop, at the clip's frame it happened
    t_connect = backend._t_connected
    assert 0.0 <= stop["at_s"] - (t_fire[0] - t_connect) <= 1.0 / WATCHDOG_CHECK_HZ + 2.0 / rig.frame_rate
    assert abs(stop["goal_writes"] - (t_fire[0] - t_connect) * rig.frame_rate) <= \
        rig.frame_rate / WATCHDOG_CHECK_HZ + 3
