"""``nsa live/replay --vmc-udp HOST[:PORT]``: a tracks model's synthesised weights as VMC protocol
OSC bundles, received here on a real localhost socket and decoded by python-osc's own parser
(``OscBundle``, ``OscMessage``; the type tags read with its ``osc_types``), not by nsa.

- one bundle per motion frame: ``/VMC/Ext/OK`` (i i i i), ``/VMC/Ext/T`` (f), one
  ``/VMC/Ext/Blend/Val`` (s f) per blendshape of the name set, ``/VMC/Ext/Blend/Apply`` last;
- names case-exact (VRM 0.x presets, VRM 1.0's, ARKit's), weights in 0..1, every weight 0 at rest
  (between events, ``rest="zero"``; the default idle: test_stream_idle.py), the VRM presets the
  documented function of the ARKit weights;
- a closed port or an unreachable host changes no servo command (as the Live Link Face stream);
- refusals in one line; pythonosc is imported by the VMC stream's module alone."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage
from pythonosc.parsing import osc_types

from nsa.cli import main
from nsa.hmm.bank import Bank
from nsa.live.stream import PacketReceiver, closed_udp_port
from nsa.live.stream_vmc import VMC_PORT, VRM_INPUTS, VRM_NAMES, VmcEncoder, VmcUdp, decode_bundle, vrm_presets
from tests.nsa.live.test_json_docs import _check, _section
from tests.nsa.live.test_live_link_stream import Tee, _run, take  # noqa: F401 - its laugh take

VRM0 = ["A", "I", "U", "E", "O", "Blink", "Blink_L", "Blink_R", "Joy", "Sorrow"]
VRM1 = ["aa", "ih", "ou", "ee", "oh", "blink", "blinkLeft", "blinkRight", "happy", "sad"]


def type_tags(m: OscMessage) -> str:
    """The message's OSC type tag string (after the address), without the leading comma."""
    _, at = osc_types.get_string(m.dgram, 0)
    tags, _ = osc_types.get_string(m.dgram, at)
    return tags[1:]


def decode(data: bytes) -> dict:
    """One datagram -> its messages checked against the protocol's frame: OK, T, Vals, Apply."""
    assert OscBundle.dgram_is_bundle(data)
    msgs = list(OscBundle(data))
    assert all(isinstance(m, OscMessage) for m in msgs)
    addr = [m.address for m in msgs]
    assert addr[:2] == ["/VMC/Ext/OK", "/VMC/Ext/T"] and addr[-1] == "/VMC/Ext/Blend/Apply", addr
    assert set(addr[2:-1]) == {"/VMC/Ext/Blend/Val"}, "the frame's values, then Apply"
    assert [type_tags(m) for m in msgs[:2]] == ["iiii", "f"] and msgs[0].params == [1, 3, 0, 1]
    assert type_tags(msgs[-1]) == "" and msgs[-1].params == []
    vals = msgs[2:-1]
    assert all(type_tags(m) == "sf" for m in vals)
    names = [m.params[0] for m in vals]
    assert len(set(names)) == len(names), "one value per blendshape"
    return {"t": msgs[1].params[0], "values": {m.params[0]: m.params[1] for m in vals}, "names": names}


def _corners() -> list[tuple[dict[str, float], dict[str, float]]]:
    return [
        ({}, {}),                                                        # rest: nothing shown
        ({"jawOpen": 1.0}, {"A": 1.0}),                                  # open, neutral lips
        ({"jawOpen": 1.0, "mouthFunnel": 1.0}, {"O": 1.0}),              # open, rounded
        ({"mouthPucker": 1.0}, {"U": 1.0}),                              # closed, rounded
        ({"mouthStretchLeft": 1.0, "mouthStretchRight": 1.0}, {"I": 1.0}),            # closed, spread
        ({"jawOpen": 1.0, "mouthStretchLeft": 1.0, "mouthStretchRight": 1.0}, {"E": 1.0}),
        ({"jawOpen": 0.5}, {"A": 0.5}),
        ({"mouthSmileLeft": 0.6, "mouthSmileRight": 0.4}, {"Joy": 0.5}),
        ({"mouthFrownLeft": 1.0, "mouthFrownRight": 1.0}, {"Sorrow": 0.5}),
        ({"mouthFrownLeft": 1.0, "mouthFrownRight": 1.0, "browInnerUp": 1.0}, {"Sorrow": 1.0}),
        ({"browInnerUp": 1.0}, {}),                                      # a yawn's brows alone: no sorrow
        ({"eyeBlinkLeft": 0.8, "eyeBlinkRight": 0.6}, {"Blink": 0.6, "Blink_L": 0.2}),
        ({"eyeBlinkRight": 1.0}, {"Blink_R": 1.0}),
        ({"jawOpen": 2.0, "mouthSmileLeft": -1.0}, {"A": 1.0}),         # out of range: clipped first
    ]


@pytest.mark.parametrize("arkit, want", _corners())
def test_vrm_presets_at_known_faces(arkit, want) -> None:
    x = np.array([arkit.get(n, 0.0) for n in VRM_INPUTS])
    got = dict(zip(VRM_NAMES["vrm0"], vrm_presets(x)))
    assert got == pytest.approx({n: want.get(n, 0.0) for n in VRM0}, abs=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-0.5, 1.5), min_size=len(VRM_INPUTS), max_size=len(VRM_INPUTS)))
def test_vrm_presets_stay_in_range_and_the_visemes_share_the_mouth(x) -> None:
    p = vrm_presets(np.array(x))
    assert np.all(p >= -1e-12) and np.all(p <= 1 + 1e-12)
    assert p[:5].sum() <= 1 + 1e-9, "the five visemes are a share of one mouth"
    w = np.clip(x, 0, 1)
    left, right = w[VRM_INPUTS.index("eyeBlinkLeft")], w[VRM_INPUTS.index("eyeBlinkRight")]
    assert p[5] + p[6] == pytest.approx(left) and p[5] + p[7] == pytest.approx(right), "each eye by its own weight"
    # A + O + E is the jaw's opening, whatever the lips do
    assert p[0] + p[3] + p[4] == pytest.approx(w[VRM_INPUTS.index("jawOpen")])


@pytest.mark.parametrize("names, want", [("vrm0", VRM0), ("vrm1", VRM1),
                                         ("arkit", ["jawOpen", "mouthSmileLeft", "eyeBlinkRight"])])
def test_one_bundle_per_frame_from_a_real_socket_with_case_exact_names(names, want) -> None:
    channels = ("JawOpen", "mouthSmileLeft", "HeadYaw", "eyeBlinkRight")   # Live Link's capital, a rotation
    t = iter([10.0, 10.0, 10.5, 11.25])
    frames = np.array([[0.0, 0.0, 0.3, 0.0], [0.7, 1.4, -0.2, 0.5], [1.0, 0.2, 0.0, -0.3]])
    with PacketReceiver() as rx:
        with VmcUdp("127.0.0.1", rx.port, channels, names, clock=lambda: next(t)) as udp:
            for k, f in enumerate(frames):
                udp.put(k, f)
            s = udp.stats()
    got = [decode(d) for _, d in rx.packets]
    assert len(got) == 3 and all(g["names"] == want for g in got)
    assert [g["t"] for g in got] == [0.0, 0.5, 1.25]                   # seconds since the stream opened
    assert all(0.0 <= v <= 1.0 for g in got for v in g["values"].values())
    assert all(v == 0.0 for v in got[0]["values"].values()), "the rest pose: every weight 0"
    enc = VmcEncoder(channels, names)
    for g, f in zip(got, frames):
        np.testing.assert_allclose([g["values"][n] for n in want], enc.weights(f), atol=1e-7)  # float32
    if names == "arkit":
        assert got[1]["values"] == pytest.approx({"jawOpen": 0.7, "mouthSmileLeft": 1.0, "eyeBlinkRight": 0.5})
    elif names == "vrm0":
        assert got[2]["values"]["A"] == pytest.approx(1.0) and got[1]["values"]["Joy"] == pytest.approx(0.5)
    assert s["kind"] == "vmc_udp" and s["names"] == names and s["blendshapes_sent"] == want
    assert s["packets_sent"] == 3 and s["send_errors"] == 0
    _check(s, _section("Live stream"), "vmc stream", always=False)
    # nsa's own reader (the bench's) reads what python-osc's parser reads
    assert [decode_bundle(d) for _, d in rx.packets] == [{"t": g["t"], "values": g["values"]} for g in got]


def test_every_frame_is_one_bundle_of_what_drives_the_head_and_rest_at_idle(tracks_bank, take) -> None:
    _, bank_dir = tracks_bank
    channels = Bank.load(bank_dir).preprocessor.channels_
    with PacketReceiver() as rx:
        with VmcUdp("127.0.0.1", rx.port, channels, "vrm0", rest="zero") as udp:
            tee = Tee(udp)
            _, _, res, _ = _run(bank_dir, take, tee)
    assert res.stop_reason == "end of input" and res.events
    got = [decode(d) for _, d in rx.packets]
    assert len(got) == len(tee.frames) == res.frames, "one bundle per motion frame, none lost on localhost"
    assert all(g["names"] == VRM0 for g in got)
    sent = np.array([[g["values"][n] for n in VRM0] for g in got])
    want = VmcEncoder(channels).weights
    np.testing.assert_allclose(sent, [want(v) for _, v in tee.frames], atol=1e-6)
    t = np.array([g["t"] for g in got])
    assert np.all(np.diff(t) >= 0)
    onset = int(round(res.events[0]["onset_s"] * 60))
    assert onset > 30
    assert np.all(sent[:onset] == 0.0) and np.all(sent[-5:] == 0.0), "rest between events: every weight 0"
    # the laugh opens the mouth (A + O + E is jawOpen) and smiles
    assert sent[:, [0, 3, 4]].sum(axis=1).max() > 0.1 and sent[:, VRM0.index("Joy")].max() > 0.2


@pytest.mark.parametrize("where", ["closed port", "unreachable host"])
def test_a_receiver_that_is_not_there_changes_no_servo_command(tracks_bank, take, where, caplog) -> None:
    _, bank_dir = tracks_bank
    _, _, res0, q0 = _run(bank_dir, take)
    host, port = ("127.0.0.1", closed_udp_port()) if where == "closed port" else ("192.0.2.1", VMC_PORT)  # TEST-NET-1
    with caplog.at_level(logging.WARNING, logger="nsa.live.stream"):
        with VmcUdp(host, port, Bank.load(bank_dir).preprocessor.channels_) as udp:
            _, _, res, q = _run(bank_dir, take, udp)
    said = [r.getMessage() for r in caplog.records if r.name == "nsa.live.stream"]
    # said once per kind of error, naming the stream and the target, not once per frame
    assert len(said) == len(res.stats["stream"]["errors_by_kind"]) and all(f"VMC UDP to {host}:{port}" in m for m in said)
    assert res.stop_reason == "end of input" and res.frames == res0.frames
    np.testing.assert_array_equal(q, q0)
    s = res.stats["stream"]
    assert s["packets_sent"] + s["dropped_would_block"] + s["send_errors"] == res.frames
    if where == "closed port":
        assert s["errors_by_kind"].get("ECONNREFUSED", 0) > 0, s
        assert "is the receiver on" in said[0]


def test_live_cli_streams_vmc_at_the_frame_rate_with_documented_stats(tracks_bank, take, tmp_path, capsys) -> None:
    _, bank_dir = tracks_bank
    stats = tmp_path / "stats.json"
    with PacketReceiver() as rx:
        assert main(["-q", "live", "--input-file", str(take), "--realtime", "--backend", "mock",
                     "--model", str(bank_dir), "--vmc-udp", f"127.0.0.1:{rx.port}", "--vmc-names", "vrm1",
                     "--stats", str(stats), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    got = [(t, decode(p)) for t, p in rx.packets]
    assert len(got) == d["frames"] and all(g["names"] == VRM1 for _, g in got)
    span = got[-1][0] - got[0][0]
    assert span > 0.8 * d["frames"] / 60, (span, d["frames"])          # paced by the audio, not a burst
    assert got[-1][1]["t"] - got[0][1]["t"] == pytest.approx(span, abs=0.25)   # /VMC/Ext/T runs in seconds
    s = d["stats"]["stream"]
    assert s["kind"] == "vmc_udp" and s["names"] == "vrm1" and s["target"] == f"127.0.0.1:{rx.port}"
    assert s["packets_sent"] == d["frames"] and s["send_errors"] == 0
    _check(d["stats"], _section("Live stats"), "nsa live stats", always=False)
    _check(s, _section("Live stream"), "nsa live vmc stream", always=False)
    assert json.loads(stats.read_text())["stats"]["stream"] == s


def test_replay_streams_vmc_in_time(tracks_bank, take, tmp_path, capsys) -> None:
    """``nsa replay CLIP --vmc-udp``: every played frame one bundle, the presets of the weights
    replay writes to tracks.csv (``--stream-rest zero``: no idle between events)."""
    from nsa.io.mocap import read_tracks

    _, bank_dir = tracks_bank
    with PacketReceiver() as rx:
        assert main(["-q", "replay", str(take), "--backend", "mock", "--model", str(bank_dir), "--out",
                     str(tmp_path / "r"), "--vmc-udp", f"127.0.0.1:{rx.port}", "--stream-rest", "zero",
                     "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    got = [decode(p) for _, p in rx.packets]
    assert len(got) == d["frames_played"] and d["stream"]["kind"] == "vmc_udp"
    tracks = read_tracks(d["files"]["tracks"])
    sent = np.array([[g["values"][n] for n in VRM0] for g in got])
    np.testing.assert_allclose(sent, [VmcEncoder(tracks.names).weights(v) for v in tracks.values], atol=1e-5)
    assert np.all(sent[:30] == 0.0) and sent[:, VRM0.index("Joy")].max() > 0.2
    _check(d["stream"], _section("Live stream"), "nsa replay vmc stream", always=False)


@pytest.mark.parametrize("argv, code, words", [
    (["--vmc-udp", "127.0.0.1:0"], 1, "39539"),
    (["--vmc-udp", "no-such-host.invalid"], 1, "does not resolve"),
    (["--vmc-udp", "127.0.0.1"], 1, "tracks model"),   # the marker model given below
    (["--vmc-udp", "127.0.0.1", "--vmc-names", "VRM0"], 2, "vrm0, vrm1, arkit"),
])
def test_refusals_are_one_line(tiny_bank_dir, take, argv, code, words, capsys) -> None:
    assert main(["live", "--input-file", str(take), "--realtime", "--backend", "mock", "--model",
                 str(tiny_bank_dir), *argv]) == code
    err = capsys.readouterr().err.strip()
    assert words in err and "--vmc" in err, err
    if code == 1:
        assert "\n" not in err, err


def test_one_stream_per_run(tiny_bank_dir, take, capsys) -> None:
    with pytest.raises(SystemExit) as e:   # argparse's usage error
        main(["live", "--input-file", str(take), "--realtime", "--backend", "mock", "--model", str(tiny_bank_dir),
              "--vmc-udp", "127.0.0.1", "--live-link-udp", "127.0.0.1"])
    assert e.value.code == 2 and "not allowed with argument --vmc-udp" in capsys.readouterr().err
    # and only in real time: replay --fast is refused before any work
    assert main(["replay", str(take), "--backend", "mock", "--fast", "--model", str(tiny_bank_dir),
                 "--vmc-udp", "127.0.0.1"]) == 2
    assert "--vmc-udp streams in real time only" in capsys.readouterr().err


def test_a_model_without_any_preset_input_is_refused() -> None:
    from nsa.errors import InputError

    with pytest.raises(InputError, match="holds none"):
        VmcEncoder(("tongueOut",), "vrm0")
    with pytest.raises(InputError, match="neither"):
        VmcEncoder(("jaw_x",), "arkit")
    VmcEncoder(("tongueOut",), "arkit")   # an ARKit name the presets do not use is fine for perfect sync


def test_pythonosc_is_imported_by_the_vmc_stream_alone() -> None:
    """Only where the stream is built: the live pipeline (and every other module) runs without it."""
    from tests.test_layering import _loaded_after_import, _third_party

    assert {v.split(" imports ")[0] for v in _third_party("nsa", ("pythonosc",))} == {"nsa.live.stream_vmc"}
    assert "pythonosc" not in _loaded_after_import("nsa.live.pipeline")
    assert "pythonosc" not in _loaded_after_import("nsa.cli")
