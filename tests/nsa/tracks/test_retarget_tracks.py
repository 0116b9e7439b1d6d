"""Tracks -> servos: the ARKit mapping table (never past the rig's limits or constraints, unknown
channels refused by name) and the fitted tracks retarget."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nsa.arkit import ARKIT_NAMES, LIVE_LINK_POSE_NAMES
from nsa.errors import InputError, ModelFileError
from nsa.retarget_tracks import (ARKIT_MAP, TracksRetarget, load_tracks_map, servos_from_tracks,
                                 tracks_driver)
from robot.config import load_rig

RIG = load_rig()
NAMES = RIG.servo_names
LIMITS = np.array([[s.min, s.max] for s in RIG.servos])
NEUTRAL = np.array([s.neutral for s in RIG.servos])
CONSTRAINTS = [(c.name, c.terms, c.min) for c in RIG.constraints]
MAP = load_tracks_map()


def test_map_covers_arkit_and_the_face() -> None:
    # every name mapped or listed unused, and Live Link Face's head/eye rotations known (unused)
    assert set(MAP.channels) == set(ARKIT_NAMES) | set(LIVE_LINK_POSE_NAMES)
    MAP.check_rig(NAMES, LIMITS, NEUTRAL, CONSTRAINTS)
    w = {n: 0.0 for n in ARKIT_NAMES}

    def q(**on: float) -> np.ndarray:
        v = np.array([[{**w, **on}[n] for n in ARKIT_NAMES]])
        return MAP.servos(v, ARKIT_NAMES, NAMES, LIMITS, NEUTRAL)[0]

    rest = q()
    np.testing.assert_allclose(rest, NEUTRAL)
    j = {n: i for i, n in enumerate(NAMES)}
    assert q(jawOpen=1)[j["jaw"]] > rest[j["jaw"]] + 0.3
    assert q(eyeBlinkLeft=1)[j["lid_l"]] > 0.9 and q(eyeBlinkLeft=1)[j["lid_r"]] == rest[j["lid_r"]]
    assert q(mouthSmileRight=1)[j["corner_r_raise"]] > 0.2 and q(mouthFrownLeft=1)[j["corner_l_raise"]] < -0.2
    for s in ("brow_inner_l", "brow_inner_r"):
        assert q(browInnerUp=1)[j[s]] > 0.3
    assert q(browOuterUpLeft=1)[j["brow_outer_l"]] > 0.3
    assert all(q(eyeLookUpLeft=1) == rest)  # unused: moves nothing


@settings(max_examples=300, deadline=None)
@given(arrays(np.float64, (8, len(ARKIT_NAMES)), elements=st.floats(-0.5, 1.5)))
def test_any_weights_stay_within_limits_and_constraints(w) -> None:
    """Weights anywhere (a noisy or synthesised track strays outside 0..1): angles within the
    limits and the lips' constraint held, without the final clip being needed for 0..1."""
    q = MAP.servos(w, ARKIT_NAMES, NAMES, LIMITS, NEUTRAL)
    assert (q >= LIMITS[:, 0] - 1e-12).all() and (q <= LIMITS[:, 1] + 1e-12).all()
    unclipped = NEUTRAL[None] + np.clip(w, 0, 1) @ MAP.matrix(ARKIT_NAMES, NAMES)
    np.testing.assert_allclose(q, unclipped, atol=1e-12)  # the table alone stays inside
    for _, terms, minimum in CONSTRAINTS:
        assert (sum(c * q[:, NAMES.index(s)] for s, c in terms.items()) >= minimum - 1e-9).all()


def test_unknown_channel_is_reported_not_dropped() -> None:
    with pytest.raises(InputError) as e:
        MAP.servos(np.zeros((2, 3)), ["jawOpen", "mouthWobble", "NeckTwist"], NAMES, LIMITS, NEUTRAL)
    msg = str(e.value)
    assert "mouthWobble" in msg and "NeckTwist" in msg and str(ARKIT_MAP) in msg and "\n" not in msg
    assert "--tracks-map" in msg and "nsa retarget fit-tracks" in msg  # not only "edit the shipped table"
    with pytest.raises(InputError, match=r"in unused \(in a copy of this table\), or give your own table"):
        MAP.servos(np.zeros((2, 2)), ["TT_x", "JAW_y"], NAMES, LIMITS, NEUTRAL)  # EMA: none is a blendshape


def test_live_link_face_capitals_match() -> None:
    q = MAP.servos(np.array([[1.0]]), ["JawOpen"], NAMES, LIMITS, NEUTRAL)
    assert q[0, NAMES.index("jaw")] > 0.4


def test_mapped_channels_absent_from_input_are_reported() -> None:
    q, info = servos_from_tracks(np.zeros((3, 1)), ["jawOpen"], MAP, NAMES, LIMITS, NEUTRAL, CONSTRAINTS)
    assert q.shape == (3, len(NAMES)) and "eyeBlinkLeft" in info["missing_channels"]


def _map_file(tmp_path, body: str):
    p = tmp_path / "m.toml"
    p.write_text('name = "t"\n' + body)
    return p


def test_bad_tables_are_one_line_errors(tmp_path) -> None:
    with pytest.raises(InputError, match="not an ARKit blendshape; did you mean 'browinnerup'") as e:
        load_tracks_map(_map_file(tmp_path, "[servo.brow_inner_l]\nbrowInerUp = 0.3\n"))
    assert e.value.field == "servo.brow_inner_l.browInerUp"
    m = load_tracks_map(_map_file(tmp_path, "[servo.jaww]\njawOpen = 0.3\n"))
    with pytest.raises(InputError, match="did you mean 'jaw'"):
        m.check_rig(NAMES, LIMITS, NEUTRAL)
    m = load_tracks_map(_map_file(tmp_path, "[servo.jaw]\njawOpen = 0.9\n"))
    with pytest.raises(InputError, match="outside the servo's limits") as e:
        m.check_rig(NAMES, LIMITS, NEUTRAL)
    assert e.value.field == "servo.jaw"
    m = load_tracks_map(_map_file(tmp_path, "[servo.upper_lip]\nmouthRollUpper = -0.14\n"
                                            "[servo.lower_lip]\nmouthRollLower = -0.19\n"))
    with pytest.raises(InputError, match="constraint lips_no_crossing"):
        m.check_rig(NAMES, LIMITS, NEUTRAL, CONSTRAINTS)
    with pytest.raises(InputError, match="expected a number"):
        load_tracks_map(_map_file(tmp_path, '[servo.jaw]\njawOpen = "wide"\n'))


def test_fitted_retarget_recovers_a_map_and_round_trips(tmp_path, rng) -> None:
    """Paired frames from a known smooth map: held-out error small, the file reproduces it."""
    ch = ["jawOpen", "eyeBlinkLeft", "mouthSmileLeft"]
    X = rng.uniform(0, 1, (800, 3))
    truth = lambda x: MAP.servos(x, ch, NAMES, LIMITS, NEUTRAL)  # noqa: E731
    ret = TracksRetarget(seed=0).fit(ch, NAMES, LIMITS, NEUTRAL, X, truth(X))
    assert ret.validation_["p95_rad"] < 0.01
    Xt = rng.uniform(0, 1, (50, 3))
    assert np.abs(ret.servos(Xt, ch) - truth(Xt)).max() < 0.02
    path = ret.save(tmp_path / "tr.npz")
    back = tracks_driver(retarget=path)
    assert isinstance(back, TracksRetarget)
    np.testing.assert_allclose(back.servos(Xt[:, ::-1], ch[::-1]), ret.servos(Xt, ch), atol=1e-9)
    with pytest.raises(InputError, match="fitted on other channels"):
        back.servos(Xt[:, :2], ch[:2])
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    (tmp_path / "bad.npz").write_bytes(bytes(raw))
    with pytest.raises((ModelFileError, InputError)):
        TracksRetarget.load(tmp_path / "bad.npz")


def test_marker_retarget_is_refused_for_tracks(tmp_path) -> None:
    from nsa.io.arrayfile import save_arrays

    p = save_arrays(tmp_path / "r.npz", "nsa-retarget", 2, {"x": np.zeros(1)}, {})
    with pytest.raises(InputError, match="not a tracks retarget") as e:
        tracks_driver(retarget=p)
    assert "\n" not in str(e.value)
