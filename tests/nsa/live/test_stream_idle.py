"""Between events a blendshape stream (``--live-link-udp``, ``--vmc-udp``) is alive as the head is:
``[idle] stream_rest = "idle"`` (the default) sends the head's own idle motion on the rest face
(``nsa.live.stream.ChannelIdle``), ``zero`` every weight 0, ``omit`` (VMC) never sends the blink
presets so the app's auto-blink keeps them.

- the stream blinks at the frames the servos blink (one generator, one seed, the same idle frames),
  another seed moves both; weights in 0..1, a blink closes to ARKit's 1, breathing sways jawOpen;
- the servo path's idle is bit for bit what it was (the formula restated here), whatever the stream
  reads of it;
- an event cross-fades out of a blink and back into idle with no step larger than the blend's own
  (smoothstep over n frames: 1.5/n of the distance, plus the targets' own step);
- omit: no blink name in any bundle, the names left to the app in the stats; Live Link Face cannot
  omit (61 values a packet) and says so in one line; the stats keys are documented."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from nsa.app.synthesize import bank_and_classifier
from nsa.cli import _live_retarget, build_gate, main
from nsa.errors import InputError
from nsa.hmm.bank import Bank
from nsa.io.audio import load_audio, save_audio
from nsa.live.config import LiveConfig
from nsa.live.motion import IdleMotion
from nsa.live.pipeline import LivePipeline
from nsa.live.sources import ArraySource
from nsa.live.stream import ChannelFrames, ChannelIdle, PacketReceiver
from nsa.live.stream_vmc import VmcEncoder
from tests.nsa.live.test_json_docs import _check, _section
from tests.nsa.live.test_live_link_stream import RIG
from tests.nsa.live.test_vmc_stream import decode

FPS = 60


class Kept:
    """A sink that keeps what it is given (``rest`` as asked)."""

    def __init__(self, rest: str = "idle") -> None:
        self.rest = rest
        self.frames: list[tuple[int, np.ndarray]] = []

    def put(self, frame: int, values: np.ndarray) -> None:
        self.frames.append((frame, np.array(values)))

    def stats(self) -> dict:
        return {"rest": self.rest}


def old_idle_poses(names, neutral, cfg: LiveConfig, frames) -> np.ndarray:
    """IdleMotion.pose as it was before the stream read it (session 24), restated: the poses of
    ``frames`` (the frames the head idles on, in order)."""
    idx = {n: i for i, n in enumerate(names)}
    breath = np.zeros(len(names))
    for n, a in cfg.breath.items():
        breath[idx[n]] = a
    closed, mask = neutral.copy(), np.zeros(len(names), dtype=bool)
    for n, v in cfg.blink.items():
        closed[idx[n]], mask[idx[n]] = v, True
    blink_len = max(1, int(round(cfg.blink_s * FPS)))
    rng = np.random.default_rng(cfg.seed)
    nxt = int(rng.uniform(*cfg.blink_every_s) * FPS)
    out = []
    for t in frames:
        o = breath * (0.5 * (1 - np.cos(2 * np.pi * t / (cfg.breath_period_s * FPS)))) + neutral
        k = t - nxt
        if 0 <= k < blink_len:
            o[mask] += np.sin(np.pi * (k + 0.5) / blink_len) * (closed - neutral)[mask]
        elif k >= blink_len:
            nxt = t + int(rng.uniform(*cfg.blink_every_s) * FPS)
        out.append(o)
    return np.array(out)


def idle_frames(total: int, events: list[tuple[int, int]]) -> list[int]:
    return [t for t in range(total) if not any(a <= t < b for a, b in events)]


@pytest.mark.parametrize("seed", [0, 11])
def test_the_servo_idle_is_bit_identical_whatever_the_stream_reads(seed) -> None:
    cfg = LiveConfig.load(seed=seed)
    neutral = np.array([s.neutral for s in RIG.servos])
    frames = idle_frames(40 * FPS, [(300, 420), (1000, 1500), (1502, 1600)])   # the head animates in between
    want = old_idle_poses(RIG.servo_names, neutral, cfg, frames)
    alone = IdleMotion(RIG.servo_names, neutral, cfg, FPS)
    watched = IdleMotion(RIG.servo_names, neutral, cfg, FPS)
    face = ChannelIdle(("jawOpen", "eyeBlinkLeft", "eyeBlinkRight"), np.zeros(3), watched,
                       cfg.stream_breath, cfg.stream_blink)
    got_alone, got_watched, faces = [], [], []
    for t in frames:
        got_alone.append(alone.pose(t).copy())
        got_watched.append(watched.pose(t).copy())
        faces.append(face.face(t).copy())      # the stream reads the same frame after the head
        watched.levels(t)                      # and again: nothing moves
    np.testing.assert_array_equal(np.array(got_alone), want)
    np.testing.assert_array_equal(np.array(got_watched), want)
    faces_ = np.array(faces)
    lid = RIG.servo_names.index("lid_l")
    head_blinking = want[:, lid] > neutral[lid]
    np.testing.assert_array_equal(faces_[:, 1] > 0, head_blinking)   # the same frames
    assert face.blinks == np.sum(np.diff(head_blinking.astype(int)) == 1) + head_blinking[0] >= 5
    # the avatar's blink is the head's sine, closing to ARKit's 1 (not the lid servo's 0.9 rad)
    np.testing.assert_allclose(faces_[:, 1], (want[:, lid] - neutral[lid]) / (cfg.blink["lid_l"] - neutral[lid]),
                               atol=1e-12)
    assert faces_[:, 1].max() > 0.99 and faces_.min() >= 0.0 and faces_.max() <= 1.0
    np.testing.assert_array_equal(faces_[:, 1], faces_[:, 2])
    jaw = RIG.servo_names.index("jaw")
    np.testing.assert_allclose(faces_[:, 0], (want[:, jaw] - neutral[jaw]) / cfg.breath["jaw"] * 0.0375, atol=1e-12)


def test_the_stream_idle_names_arkit_weights_only() -> None:
    cfg = LiveConfig.load()
    idle = IdleMotion(RIG.servo_names, np.array([s.neutral for s in RIG.servos]), cfg, FPS)
    with pytest.raises(InputError, match=r"idle\.stream_blink.*'eyeClose'"):
        ChannelIdle(("eyeBlinkLeft",), np.zeros(1), idle, {}, {"eyeClose": 1.0})
    # a name the model lacks is skipped (a model of mouth shapes only idles by breathing)
    c = ChannelIdle(("jawOpen",), np.zeros(1), idle, cfg.stream_breath, cfg.stream_blink)
    assert max(float(c.face(t)[0]) for t in range(4 * FPS)) == pytest.approx(0.0375, rel=1e-3)


def _step_bound(goals: np.ndarray, starts: dict[int, int], last: np.ndarray) -> np.ndarray:
    """Per frame k >= 1, the largest |out[k] - out[k-1]| a smoothstep blend of n frames from the
    frozen pose at its start toward the moving goal can make: 1.5/n |goal - from| + |goal step|."""
    bound = np.zeros_like(goals)
    n, frm = 1, last[0]
    for k in range(1, len(goals)):
        if k in starts:
            n, frm = starts[k], last[k - 1]
        bound[k] = 1.5 / n * np.abs(goals[k] - frm) + np.abs(goals[k] - goals[k - 1])
    return bound


def test_an_event_cross_fades_out_of_a_blink_and_back_into_idle() -> None:
    cfg = LiveConfig.load()
    channels = ("jawOpen", "mouthSmileLeft", "eyeBlinkLeft", "eyeBlinkRight")
    idle = IdleMotion(RIG.servo_names, np.array([s.neutral for s in RIG.servos]), cfg, FPS)
    frames = ChannelFrames(Kept(), np.zeros(4), ChannelIdle(channels, np.zeros(4), idle, cfg.stream_breath,
                                                            cfg.stream_blink))
    n_in, n_out = round(cfg.blend_in_s * FPS), round(cfg.blend_out_s * FPS)
    event = np.array([0.6, 0.8, 0.0, 0.0])   # a laugh's open, smiling face, eyes open
    goals, starts, t = [], {}, 0
    while True:                               # idle until a blink is closed
        idle.pose(t)
        goals.append(frames.idle.face(t).copy())
        frames.emit(t, None)
        t += 1
        if goals[-1][2] > 0.99:
            break
    onset = t
    frames.start_blend(n_in)
    starts[onset] = n_in
    for t in range(onset, onset + 40):
        goals.append(event)
        frames.emit(t, event)
    offset = onset + 40
    frames.start_blend(n_out)
    starts[offset] = n_out
    for t in range(offset, offset + 12 * FPS):   # long enough to see idle blinks again
        idle.pose(t)
        goals.append(frames.idle.face(t).copy())
        frames.emit(t, None)
    out = np.array([v for _, v in frames.sink.frames])
    steps = np.abs(np.diff(out, axis=0))
    bound = _step_bound(np.array(goals), starts, out)[1:]
    assert np.all(steps <= bound + 1e-12), np.argwhere(steps > bound + 1e-12)[:5]
    # the eye that was shut when the event began opens over the blend, not in one frame
    assert out[onset, 2] > 0.9 and steps[onset - 1, 2] <= 1.5 / n_in + 1e-12 and steps[onset, 2] > 0
    assert out.min() >= 0.0 and out.max() <= 1.0
    np.testing.assert_array_equal(out[offset + n_out:], np.array(goals)[offset + n_out:])   # idle again
    assert out[offset + n_out:, 2].max() > 0.99, "and it blinks again after the event"
    assert frames.stats()["rest_frames"] == len(out) - 40 and frames.stats()["idle_blinks"] >= 2


def test_zero_omit_and_a_still_head_send_no_idle() -> None:
    cfg = LiveConfig.load()
    idle = IdleMotion(RIG.servo_names, np.array([s.neutral for s in RIG.servos]), cfg, FPS)
    for rest in ("zero", "omit"):
        f = ChannelFrames(Kept(rest), np.zeros(2), ChannelIdle(("jawOpen", "eyeBlinkLeft"), np.zeros(2), idle,
                                                               cfg.stream_breath, cfg.stream_blink))
        for t in range(10 * FPS):
            f.emit(t, None)
        assert all(np.all(v == 0.0) for _, v in f.sink.frames)
        assert f.stats()["idle_blinks"] == 0 and f.stats()["rest_frames"] == 10 * FPS
    # a head whose idle is switched off ([idle] enabled = false) rests still, and so does the avatar
    off = IdleMotion(RIG.servo_names, np.array([s.neutral for s in RIG.servos]), LiveConfig.load(idle=False), FPS)
    f = ChannelFrames(Kept("idle"), np.zeros(2), ChannelIdle(("jawOpen", "eyeBlinkLeft"), np.zeros(2), off,
                                                            cfg.stream_breath, cfg.stream_blink))
    for t in range(10 * FPS):
        off.pose(t)
        f.emit(t, None)
    assert all(np.all(v == 0.0) for _, v in f.sink.frames) and f.stats()["idle_blinks"] == 0


@pytest.fixture(scope="module")
def quiet_laugh(tracks_bank, tmp_path_factory):
    """7 s of a quiet room, a corpus laugh, 7 s of quiet: idle blinks before and after an event."""
    corpus, _ = tracks_bank
    x = load_audio(corpus / "audio" / "P01_laugh_02.wav", sr=48000).samples
    rng = np.random.default_rng(8)
    before, after = (rng.normal(0, 1e-3, int(7.0 * 48000)).astype(np.float32) for _ in range(2))
    return save_audio(tmp_path_factory.mktemp("idle_take") / "laugh.wav",
                      np.concatenate([before, x / np.abs(x).max() * 0.5, after]), 48000)


def _session(bank_dir, wav, seed: int, rest: str = "idle"):
    sink = Kept(rest)
    bank, classifier = bank_and_classifier(Bank.load(bank_dir))   # as nsa live --model takes it
    gate, clock = build_gate("mock", RIG)
    pipe = LivePipeline(bank, _live_retarget(bank, RIG), gate, classifier=classifier,
                        config=LiveConfig.load(seed=seed), frame_clock=clock, stream=sink)
    pipe.warm_up()
    res = pipe.run(ArraySource(load_audio(wav, sr=bank.sr).samples, bank.sr))
    q = np.array([[w.targets[n] for n in RIG.servo_names] for w in gate.backend.writes])
    return res, bank, sink, q, pipe.neutral


def _onsets(x: np.ndarray) -> set[int]:
    return {int(i) + 1 for i in np.flatnonzero(np.diff((x > 0).astype(int)) == 1)}


@pytest.mark.parametrize("seed", [0, 5])
def test_a_live_session_blinks_the_avatar_when_the_head_blinks(tracks_bank, quiet_laugh, seed) -> None:
    _, bank_dir = tracks_bank
    res, bank, sink, q, neutral = _session(bank_dir, quiet_laugh, seed)
    assert res.events and len(sink.frames) == len(q) == res.frames
    ch = bank.preprocessor.channels_
    w = np.array([v for _, v in sink.frames])   # as synthesised: an encoder clips to 0..1 (their tests)
    lid, jaw = RIG.servo_names.index("lid_l"), RIG.servo_names.index("jaw")
    ev = res.events[0]
    on, off = int(round(ev["onset_s"] * FPS)), int(round(ev["offset_s"] * FPS))
    quiet = np.r_[0:on - 1, off + round(LiveConfig.load().blend_out_s * FPS) + 60:len(q)]
    assert w[quiet].min() >= 0.0 and w[quiet].max() <= 1.0   # the idle face itself is in range
    blink = w[:, ch.index("eyeBlinkLeft")]
    head = np.where(q[:, lid] > neutral[lid] + 1e-4, 1.0, 0.0)   # the lid servo leaving neutral
    avatar = _onsets(blink[quiet] * 1.0) - {0}
    assert avatar and avatar == _onsets(head[quiet]) - {0}, "the avatar starts each blink on the head's frame"
    assert len(avatar) >= 2 and blink[quiet].max() > 0.99
    np.testing.assert_array_equal(blink[quiet], w[quiet, ch.index("eyeBlinkRight")])   # both eyes at idle
    # breathing: jawOpen sways with the head's jaw between events
    j = w[quiet, ch.index("jawOpen")]
    assert 0.03 < j.max() <= 0.0375 + 1e-9 and np.corrcoef(j, q[quiet, jaw])[0, 1] > 0.9
    assert res.stats["stream"]["idle_blinks"] >= len(avatar)
    if seed == 5:   # another seed: other frames, for both
        _, _, sink0, _, _ = _session(bank_dir, quiet_laugh, 0)
        blink0 = np.array([v for _, v in sink0.frames])[:, ch.index("eyeBlinkLeft")]
        assert _onsets(blink0[quiet]) != _onsets(blink[quiet])


def test_live_cli_omit_leaves_the_blinks_to_the_app(tracks_bank, quiet_laugh, capsys) -> None:
    _, bank_dir = tracks_bank
    with PacketReceiver() as rx:
        assert main(["-q", "live", "--input-file", str(quiet_laugh), "--realtime", "--backend", "mock",
                     "--model", str(bank_dir), "--vmc-udp", f"127.0.0.1:{rx.port}", "--stream-rest", "omit",
                     "--duration", "3", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    got = [decode(p) for _, p in rx.packets]
    want = ["A", "I", "U", "E", "O", "Joy", "Sorrow"]
    assert len(got) == d["frames"] and all(g["names"] == want for g in got)
    s = d["stats"]["stream"]
    assert s["rest"] == "omit" and s["blendshapes_left_to_app"] == ["Blink", "Blink_L", "Blink_R"]
    assert s["idle_blinks"] == 0 and s["rest_frames"] == d["frames"]   # 3 s of quiet: no event
    assert all(v == 0.0 for g in got for v in g["values"].values())
    _check(s, _section("Live stream"), "nsa live vmc stream (omit)")
    enc = VmcEncoder(Bank.load(bank_dir).preprocessor.channels_, "arkit", omit_blinks=True)
    assert not {"eyeBlinkLeft", "eyeBlinkRight"} & set(enc.blendshapes) and "jawOpen" in enc.blendshapes
    assert enc.stats()["blendshapes_left_to_app"] == ["eyeBlinkLeft", "eyeBlinkRight"]
    assert len(enc.weights(np.zeros(len(Bank.load(bank_dir).preprocessor.channels_)))) == len(enc.blendshapes)


def test_live_cli_idles_by_default_and_live_link_cannot_omit(tracks_bank, quiet_laugh, capsys) -> None:
    _, bank_dir = tracks_bank
    with PacketReceiver() as rx:
        assert main(["-q", "live", "--input-file", str(quiet_laugh), "--realtime", "--backend", "mock",
                     "--model", str(bank_dir), "--vmc-udp", f"127.0.0.1:{rx.port}", "--duration", "6",
                     "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    got = [decode(p) for _, p in rx.packets]
    s = d["stats"]["stream"]
    assert s["rest"] == "idle" and s["blendshapes_left_to_app"] == [] and s["idle_blinks"] >= 1
    assert max(g["values"]["Blink"] for g in got) > 0.99 and max(g["values"]["A"] for g in got) > 0.03
    _check(d["stats"], _section("Live stats"), "nsa live stats", always=False)
    _check(s, _section("Live stream"), "nsa live vmc stream (idle)")
    assert main(["live", "--input-file", str(quiet_laugh), "--realtime", "--backend", "mock", "--model",
                 str(bank_dir), "--live-link-udp", "127.0.0.1", "--stream-rest", "omit"]) == 2
    err = capsys.readouterr().err.strip()
    assert "61 values" in err and "--stream-rest" in err and "\n" not in err, err
