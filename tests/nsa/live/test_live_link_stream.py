"""``nsa live --live-link-udp HOST:PORT``: a tracks model's synthesised ARKit weights as Live Link
Face UDP packets, received here on a real localhost socket and decoded by a decoder written in
this file from the packet layout (PyLiveLinkFace's, restated below), not by nsa's own.

- every motion frame is one packet, in order, holding what the pipeline produced (the weights
  that drive the head: the servo commands are the ARKit map of them), stamped with the local time
  of day (the clock's own tests: test_live_link_timecode.py);
- between events the rest pose is sent, not nothing (an engine drops a silent subject): here with
  ``rest="zero"`` (every weight 0); the default, the head's idle on it, is test_stream_idle.py's;
- paced, the packets come at the model's frame rate, not in a burst;
- a closed port or an unreachable host neither stops the run nor changes a servo command; the
  errors are counted in the stats JSON (documented in docs/JSON.md);
- a marker model, a bad HOST:PORT and a run faster than real time are one-line refusals."""

from __future__ import annotations

import json
import struct
import time
from pathlib import Path

import numpy as np
import pytest

from nsa.app.synthesize import bank_and_classifier
from nsa.arkit import ARKIT_NAMES
from nsa.cli import _live_retarget, build_gate, main
from nsa.hmm.bank import Bank
from nsa.io.audio import load_audio, save_audio
from nsa.live.config import LiveConfig
from nsa.live.pipeline import LivePipeline
from nsa.live.sources import ArraySource
from nsa.live.stream import LiveLinkPacket, LiveLinkUdp, PacketReceiver, closed_udp_port, decode_packet
from nsa.retarget_tracks import load_tracks_map
from robot.config import load_rig
from tests.nsa.live.test_json_docs import _check, _section

RIG = load_rig()
LIMITS = np.array([[s.min, s.max] for s in RIG.servos])
NEUTRAL = np.array([s.neutral for s in RIG.servos])

# The packet's 61 values (PyLiveLinkFace's FaceBlendShape enum): ARKit's 52 in ARKit's documented
# order, then the nine rotations. Restated: ARKit's own list, and the enum's indices of the four
# that the app's CSV export orders the other way round.
ENUM = [n[0].upper() + n[1:] for n in ARKIT_NAMES] + [
    "HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
    "RightEyeYaw", "RightEyePitch", "RightEyeRoll"]
assert (ENUM.index("JawLeft"), ENUM.index("JawRight"), ENUM.index("MouthLeft"), ENUM.index("MouthRight")) \
    == (15, 16, 21, 22)


def decode(data: bytes) -> dict:
    """The layout: uint32 LE version; 37-byte device id; int32 BE name length + name; uint32 BE
    frame, float32 BE sub-frame; int32 BE fps, int32 BE denominator; uint8 count; count float32 BE."""
    (version,) = struct.unpack("<I", data[:4])
    device = data[4:41].decode("utf-8")
    (n,) = struct.unpack(">i", data[41:45])
    at = 45 + n
    (frame,) = struct.unpack(">I", data[at:at + 4])
    (sub,) = struct.unpack(">f", data[at + 4:at + 8])
    fps, den = struct.unpack(">ii", data[at + 8:at + 16])
    count = data[at + 16]
    assert len(data) == at + 17 + 4 * count, "trailing or missing bytes"
    values = struct.unpack(f">{count}f", data[at + 17:])
    return {"version": version, "device": device, "subject": data[45:at].decode("utf-8"), "frame": frame,
            "sub": sub, "fps": fps, "den": den, "count": count, "values": dict(zip(ENUM, values))}


def time_of_day() -> float:
    """Local seconds since midnight now, worked out here rather than by nsa."""
    w = time.time()
    return (w + time.localtime(w).tm_gmtoff) % 86400.0


def assert_stamped_between(got: list[dict], before: float, after: float) -> None:
    """Frame times (frame + sub-frame, over fps) increase packet by packet, within the local time
    of day the run took (a run across midnight is not checked against the window)."""
    t = np.array([(g["frame"] + g["sub"]) / g["fps"] for g in got])
    assert all(0.0 <= g["sub"] < 1.0 for g in got)
    assert np.all(np.diff(t) > 0), "frame times never repeat or go back"
    if before <= after:
        assert before - 0.02 <= t[0] and t[-1] <= after + 0.02, (before, t[0], t[-1], after)


class Tee:
    """What the pipeline hands the stream, kept, then sent on."""

    def __init__(self, inner: LiveLinkUdp) -> None:
        self.inner = inner
        self.rest = inner.rest
        self.frames: list[tuple[int, np.ndarray]] = []

    def put(self, frame: int, values: np.ndarray) -> None:
        self.frames.append((frame, np.array(values)))
        self.inner.put(frame, values)

    def stats(self) -> dict:
        return self.inner.stats()


@pytest.fixture(scope="module")
def take(tracks_bank, tmp_path_factory) -> Path:
    """A laugh of the corpus after a second of quiet room, and 2.5 s of it after (the detector's
    1 s hangover and the fade out)."""
    corpus, _ = tracks_bank
    x = load_audio(corpus / "audio" / "P01_laugh_02.wav", sr=48000).samples
    rng = np.random.default_rng(5)
    before, after = (rng.normal(0, 1e-3, int(s * 48000)).astype(np.float32) for s in (1.0, 2.5))
    return save_audio(tmp_path_factory.mktemp("llf_take") / "laugh.wav",
                      np.concatenate([before, x / np.abs(x).max() * 0.5, after]), 48000)


def _pipeline(bank_dir: Path, stream=None):
    bank, classifier = bank_and_classifier(Bank.load(bank_dir))   # as nsa live --model takes it
    gate, clock = build_gate("mock", RIG)
    pipe = LivePipeline(bank, _live_retarget(bank, RIG), gate, classifier=classifier, config=LiveConfig.load(),
                        frame_clock=clock, stream=stream)
    return pipe, bank, gate


def _run(bank_dir: Path, wav: Path, stream=None):
    pipe, bank, gate = _pipeline(bank_dir, stream)
    pipe.warm_up()
    res = pipe.run(ArraySource(load_audio(wav, sr=bank.sr).samples, bank.sr), record=None)
    return pipe, bank, res, np.array([[w.targets[n] for n in RIG.servo_names] for w in gate.backend.writes])


def test_every_frame_is_one_packet_of_what_drives_the_head_and_rest_at_idle(tracks_bank, take) -> None:
    _, bank_dir = tracks_bank
    with PacketReceiver() as rx:
        with LiveLinkUdp("127.0.0.1", rx.port, Bank.load(bank_dir).preprocessor.channels_, 60.0, rest="zero") as udp:
            tee = Tee(udp)
            before = time_of_day()
            pipe, bank, res, q = _run(bank_dir, take, tee)
            after = time_of_day()
    assert res.stop_reason == "end of input" and res.events
    got = [decode(d) for _, d in rx.packets]
    assert len(got) == len(tee.frames) == res.frames, "one packet per motion frame, none lost on localhost"
    assert_stamped_between(got, before, after)
    g0 = got[0]
    assert (g0["version"], g0["count"], g0["fps"], g0["den"], g0["subject"]) == (6, 61, 60, 1, "nsa")
    assert g0["device"].startswith("$") and len({g["device"] for g in got}) == 1
    channels = bank.preprocessor.channels_
    sent = np.array([[g["values"][c[0].upper() + c[1:]] for c in channels] for g in got])
    put = np.array([v for _, v in tee.frames])
    np.testing.assert_allclose(sent, np.clip(put, 0, 1), atol=1e-6)  # float32 on the wire, ARKit's 0..1
    absent = [n for n in ENUM if n[0].lower() + n[1:] not in channels]
    assert all(g["values"][n] == 0.0 for g in got for n in absent)
    # the weights are what drives the head: the servo commands are the ARKit map of them
    want = load_tracks_map().servos(put, channels, RIG.servo_names, LIMITS, NEUTRAL)
    jaw = RIG.servo_names.index("jaw")
    assert len(q) == len(want) and np.corrcoef(want[:, jaw], q[:, jaw])[0, 1] > 0.95
    # the laugh animates (it opens the jaw and smiles); before its onset every frame is the rest pose
    onset = int(round(res.events[0]["onset_s"] * 60))
    assert onset > 30
    assert np.all(sent[:onset] == 0.0), "rest pose at idle: ARKit's neutral, every weight 0"
    assert sent[:, channels.index("mouthSmileLeft")].max() > 0.2 and sent[:, channels.index("jawOpen")].max() > 0.1
    # and after the event has faded out, rest again
    assert np.all(sent[-5:] == 0.0)


def test_the_encoder_round_trips_through_nsas_decoder_and_clips_only_weights() -> None:
    pkt = LiveLinkPacket("face", device_id="0" * 36)
    values = np.linspace(-0.5, 1.5, 61)
    data = pkt.encode(7, 60, values.astype(np.float32).astype(float))
    a, b = decode(data), decode_packet(data)
    assert a["frame"] == b["frame"] == 7 and a["subject"] == b["subject"] == "face" and b["device_id"] == "$" + "0" * 36
    assert list(b["values"]) == ENUM
    np.testing.assert_allclose(list(a["values"].values()), list(b["values"].values()))
    # LiveLinkUdp clips the 52 weights to 0..1, not the rotations (radians)
    with PacketReceiver() as rx:
        with LiveLinkUdp("127.0.0.1", rx.port, ("jawOpen", "HeadYaw", "mouthLeft"), 60.0) as udp:
            udp.put(3, np.array([1.7, -0.4, 0.25]))
    (d,) = [decode(p) for _, p in rx.packets]
    assert (d["values"]["JawOpen"], d["values"]["MouthLeft"], d["values"]["MouthRight"]) == (1.0, 0.25, 0.0)
    assert d["values"]["HeadYaw"] == pytest.approx(-0.4)


@pytest.mark.parametrize("where", ["closed port", "unreachable host"])
def test_a_target_that_is_not_there_changes_no_servo_command(tracks_bank, take, where) -> None:
    _, bank_dir = tracks_bank
    _, _, res0, q0 = _run(bank_dir, take)
    host, port = ("127.0.0.1", closed_udp_port()) if where == "closed port" else ("192.0.2.1", 11111)  # TEST-NET-1
    with LiveLinkUdp(host, port, Bank.load(bank_dir).preprocessor.channels_, 60.0) as udp:
        _, _, res, q = _run(bank_dir, take, udp)
    assert res.stop_reason == "end of input" and res.frames == res0.frames
    np.testing.assert_array_equal(q, q0)
    s = res.stats["stream"]
    assert s["packets_sent"] + s["dropped_would_block"] + s["send_errors"] == res.frames
    if where == "closed port":  # the kernel reports the ICMP "port unreachable" on the next send
        assert s["errors_by_kind"].get("ECONNREFUSED", 0) > 0, s


def test_live_cli_streams_at_the_frame_rate_with_documented_stats(tracks_bank, take, tmp_path, capsys) -> None:
    _, bank_dir = tracks_bank
    stats = tmp_path / "stats.json"
    before = time_of_day()
    with PacketReceiver() as rx:
        assert main(["-q", "live", "--input-file", str(take), "--realtime", "--backend", "mock",
                     "--model", str(bank_dir), "--live-link-udp", f"127.0.0.1:{rx.port}",
                     "--live-link-subject", "Voice", "--stats", str(stats), "--json"]) == 0
    after = time_of_day()
    d = json.loads(capsys.readouterr().out)
    got = [(t, decode(p)) for t, p in rx.packets]
    assert len(got) == d["frames"] and {g["subject"] for _, g in got} == {"Voice"}
    assert_stamped_between([g for _, g in got], before, after)
    # sent in real time, the packets' time-of-day stamps advance as the receiver's clock does
    stamped = (got[-1][1]["frame"] + got[-1][1]["sub"] - got[0][1]["frame"] - got[0][1]["sub"]) / 60
    assert stamped == pytest.approx(got[-1][0] - got[0][0], abs=0.25)
    # paced by the audio, not sent in a burst: the packets span (nearly) the clip's length
    span = got[-1][0] - got[0][0]
    assert span > 0.8 * d["frames"] / 60, (span, d["frames"])
    s = d["stats"]["stream"]
    assert s["packets_sent"] == d["frames"] and s["send_errors"] == 0 and s["target"] == f"127.0.0.1:{rx.port}"
    _check(d["stats"], _section("Live stats"), "nsa live stats", always=False)
    _check(s, _section("Live stream"), "nsa live stream")
    assert json.loads(stats.read_text())["stats"]["stream"] == s


@pytest.mark.parametrize("argv, code, words", [
    (["--live-link-udp", "127.0.0.1:99999"], 1, "HOST[:PORT]"),
    (["--live-link-udp", "no-such-host.invalid:11111"], 1, "does not resolve"),
    (["--live-link-udp", "127.0.0.1"], 1, "tracks model"),   # the marker model given below
])
def test_refusals_are_one_line(tiny_bank_dir, take, argv, code, words, capsys) -> None:
    assert main(["live", "--input-file", str(take), "--realtime", "--backend", "mock", "--model",
                 str(tiny_bank_dir), *argv]) == code
    err = capsys.readouterr().err.strip()
    assert words in err and "--live-link-udp" in err and "\n" not in err, err


def test_faster_than_real_time_is_refused(tracks_bank, take, capsys) -> None:
    _, bank_dir = tracks_bank
    assert main(["live", "--input-file", str(take), "--backend", "mock", "--model", str(bank_dir),
                 "--live-link-udp", "127.0.0.1"]) == 2
    assert "real time" in capsys.readouterr().err


def test_a_tracks_model_rests_at_arkits_neutral_offline_too(tracks_bank, take, tmp_path) -> None:
    """Silence and ``other`` rest at the bank's neutral face; for ARKit weights that is 0 (ARKit's
    neutral expression), not the median training frame (a laugh/yawn corpus's median jawOpen left
    the mouth open at rest), and the same rest the stream sends between events."""
    from nsa.io.mocap import read_tracks
    from nsa.live.pipeline import bank_neutral_face

    _, bank_dir = tracks_bank
    bank = Bank.load(bank_dir)
    assert np.all(bank_neutral_face(bank) == 0.0)   # every channel of this bank is an ARKit weight
    out = tmp_path / "s.csv"
    assert main(["-q", "synth", str(bank_dir), str(take), "-o", str(out)]) == 0
    synth = read_tracks(out)
    assert np.all(synth.values[:30] == 0.0), synth.values[:30].max(axis=0)   # the quiet second before the laugh
    assert synth.values[:, synth.names.index("jawOpen")].max() > 0.1


@pytest.mark.parametrize("text, want", [
    ("127.0.0.1", ("127.0.0.1", 11111)),            # Unreal's Live Link Face port by default
    ("localhost:5000", ("localhost", 5000)),
    ("[::1]:11112", ("::1", 11112)),
    ("[::1]", ("::1", 11111)),
])
def test_targets(text, want) -> None:
    from nsa.live.stream import parse_target

    assert parse_target(text) == want


@pytest.mark.parametrize("text", ["", ":11111", "host:", "host:0", "host:x", "a:b:c"])
def test_bad_targets_name_the_flag(text) -> None:
    from nsa.errors import InputError
    from nsa.live.stream import parse_target

    with pytest.raises(InputError, match="--live-link-udp"):
        parse_target(text)


def test_replay_streams_each_played_frame_in_time(tracks_bank, take, tmp_path, capsys) -> None:
    """``nsa replay CLIP --live-link-udp``: an engine previews a recorded clip in time with the
    head (and ``--play-audio``'s sound): every played frame is one packet, the weights replay
    writes to tracks.csv (``--stream-rest zero``: no idle between events), at the frame rate."""
    from nsa.io.mocap import read_tracks

    _, bank_dir = tracks_bank
    before = time_of_day()
    with PacketReceiver() as rx:
        assert main(["-q", "replay", str(take), "--backend", "mock", "--model", str(bank_dir), "--out",
                     str(tmp_path / "r"), "--live-link-udp", f"127.0.0.1:{rx.port}", "--stream-rest", "zero",
                     "--json"]) == 0
    after = time_of_day()
    d = json.loads(capsys.readouterr().out)
    got = [decode(p) for _, p in rx.packets]
    assert len(got) == d["frames_played"]
    assert_stamped_between(got, before, after)
    tracks = read_tracks(d["files"]["tracks"])
    sent = np.array([[g["values"][c[0].upper() + c[1:]] for c in tracks.names] for g in got])
    np.testing.assert_allclose(sent, tracks.values, atol=1e-5)   # float32 on the wire, %.6g in the file
    assert np.all(sent[:30] == 0.0) and sent[:, tracks.names.index("mouthSmileLeft")].max() > 0.2
    span = rx.packets[-1][0] - rx.packets[0][0]
    assert span > 0.8 * d["frames_played"] / 60, span
    s = d["stream"]
    assert s["packets_sent"] == d["frames_played"] and s["send_errors"] == 0
    _check(d, _section("`nsa replay"), "nsa replay", always=False)
    _check(s, _section("Live stream"), "nsa replay stream")
    # faster than real time is refused before any work
    assert main(["replay", str(take), "--backend", "mock", "--fast", "--model", str(bank_dir),
                 "--live-link-udp", "127.0.0.1"]) == 2
    assert "real time" in capsys.readouterr().err


def test_replay_refuses_a_marker_model_in_one_line(tiny_bank_dir, take, tmp_path, capsys) -> None:
    assert main(["replay", str(take), "--backend", "mock", "--model", str(tiny_bank_dir), "--out",
                 str(tmp_path / "r"), "--live-link-udp", "127.0.0.1"]) == 1
    err = capsys.readouterr().err.strip()
    assert "tracks model" in err and "--live-link-udp" in err and "\n" not in err, err
