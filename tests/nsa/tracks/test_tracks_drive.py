"""A tracks model drives the head in `nsa replay` and `nsa live`: its synthesised channels go
through config/arkit_map.toml (or a fitted tracks retarget) onto the servos, within the limits,
and replay writes the channels as a tracks CSV beside the servo trajectory."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from nsa.cli import _live_retarget, main
from nsa.corpus.tracks import TRACK_CHANNELS
from nsa.errors import InputError
from nsa.io.mocap import read_tracks
from nsa.io.servocsv import read_servo_csv
from nsa.retarget_tracks import TracksServos, load_tracks_map
from robot.config import load_rig

RIG = load_rig()
LIMITS = np.array([[s.min, s.max] for s in RIG.servos])
NEUTRAL = np.array([s.neutral for s in RIG.servos])


def test_replay_drives_the_servos_and_writes_the_channels(tracks_bank, tmp_path, capsys) -> None:
    corpus, bank = tracks_bank
    out = tmp_path / "rep"
    assert main(["-q", "replay", str(corpus / "audio" / "P01_laugh_02.wav"), "--model", str(bank),
                 "--backend", "mock", "--fast", "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["action"] == "laugh" and s["limit_violations"] == 0
    assert "markers" not in s["files"] and s["files"]["tracks"] == str(out / "tracks.csv")
    synthesised = read_tracks(out / "tracks.csv")
    assert synthesised.names == TRACK_CHANNELS and len(synthesised.values) == s["frames_played"]
    assert synthesised.values.min() >= 0.0 and synthesised.values.max() <= 1.0  # ARKit's range, as synth writes
    q, _ = read_servo_csv(out / "servos_sent.csv", RIG.servo_names, NEUTRAL)
    jaw = RIG.servo_names.index("jaw")
    assert q[:, jaw].max() > NEUTRAL[jaw] + 0.05  # the laugh opens the jaw
    assert (q >= LIMITS[:, 0] - 1e-9).all() and (q <= LIMITS[:, 1] + 1e-9).all()
    # the servo angles are the map's, frame by frame, of what was synthesised (before planning)
    want = load_tracks_map().servos(synthesised.values, synthesised.names, RIG.servo_names, LIMITS, NEUTRAL)
    planned, _ = read_servo_csv(out / "servos.csv", RIG.servo_names, NEUTRAL)
    assert np.corrcoef(want[:, jaw], planned[:, jaw])[0, 1] > 0.9


def test_live_runs_a_tracks_model(tracks_bank, capsys) -> None:
    corpus, bank = tracks_bank
    assert main(["-q", "live", "--input-file", str(corpus / "audio" / "P02_yawn_01.wav"), "--model", str(bank),
                 "--backend", "mock", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] > 60 and s["stop_reason"] and any(e["action"] for e in s["events"])


def test_channels_the_map_cannot_place_are_refused_before_anything_moves() -> None:
    with pytest.raises(InputError) as e:
        TracksServos(load_tracks_map(), ("jawOpen", "TT_x"), RIG.servo_names, LIMITS, NEUTRAL)
    assert "TT_x" in str(e.value) and "\n" not in str(e.value)


def test_one_frame_and_many_frames() -> None:
    ts = TracksServos(load_tracks_map(), ("jawOpen", "eyeBlinkLeft"), RIG.servo_names, LIMITS, NEUTRAL)
    one = ts.markers_to_servos(np.array([[1.0], [0.0]]))            # (C, 1): one synthesised frame
    many = ts.markers_to_servos(np.array([[[1.0], [0.0]], [[0.0], [1.0]]]))  # (T, C, 1)
    assert one.shape == (len(RIG.servo_names),) and many.shape == (2, len(RIG.servo_names))
    np.testing.assert_allclose(one, many[0])
    assert many[1, RIG.servo_names.index("lid_l")] > 0.8 and ts.neutral_q_ is not None


def test_tracks_map_with_a_marker_model_is_a_one_line_error(tmp_path) -> None:
    markers_bank = SimpleNamespace(preprocessor=SimpleNamespace(kind="markers"))
    with pytest.raises(InputError, match="--tracks-map maps a tracks model"):
        _live_retarget(markers_bank, RIG, None, str(tmp_path / "map.toml"))
