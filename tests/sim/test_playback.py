"""Playback through the safety gate: limits and speed caps hold whatever is asked, the summary
is JSON, the chain markers -> retarget -> sim beats holding neutral, and bad files are clear."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from robot.config import load_rig
from sim.errors import TargetError
from nsa.errors import InputError
from sim.playback import load_motion, play


def test_limits_and_speed_caps_hold_for_wild_targets(face_rig, rng) -> None:
    lo, hi = face_rig.limits[:, 0], face_rig.limits[:, 1]
    wild = rng.uniform(lo - 0.5, hi + 0.5, size=(90, len(lo)))  # beyond the limits, jumping every frame
    rep = play(wild, 60.0, plan=False)  # the raw targets reach the gate, which must hold them
    assert rep.limit_violations() == {} and rep.speed_violations() == {}
    assert np.all(rep.sent_q >= lo - 1e-12) and np.all(rep.sent_q <= hi + 1e-12)
    clips = rep.gate_stats["clips_by_kind"]
    assert clips["limit"] > 0 and clips["velocity"] + clips["acceleration"] > 0
    planned = play(wild, 60.0)  # planned within the caps first: the gate has nothing left to cut
    assert planned.limit_violations() == {} and planned.speed_violations() == {}
    assert sum(planned.gate_stats["clips_by_kind"].values()) == 0
    assert planned.to_json()["planned"] is True
    summary = json.loads(json.dumps(rep.to_json()))
    assert summary["frames"] == 90 and summary["real_time_factor"] > 0
    assert set(summary["tracking_mm"]["rms_by_group"]) >= {"mouth", "brows", "lids"}


def test_smooth_servo_motion_is_tracked_closely(smooth_poses) -> None:
    q = smooth_poses(120)
    rep = play(q, 60.0, settle_s=0.5)
    tr = rep.tracking_mm()
    print(f"tracking rms {tr['rms']:.3f} mm p95 {tr['p95']:.3f} mm")
    assert tr["rms"] < 1.5
    np.testing.assert_allclose(rep.achieved_q[-1], q[-1], atol=0.01)  # settled on the last pose


def test_commanding_early_makes_up_for_the_servo_lag(smooth_poses) -> None:
    q = smooth_poses(120, n_keys=9)  # brisk: a new pose every quarter second
    on_time = play(q, 60.0, lead_frames=0).tracking_mm()["rms"]
    early = play(q, 60.0, lead_frames=2).tracking_mm()["rms"]
    print(f"tracking rms: commanded on time {on_time:.3f} mm, two frames early {early:.3f} mm")
    assert early < 0.8 * on_time
    with pytest.raises(TargetError, match="lead_frames"):
        play(q, 60.0, lead_frames=-1)


def test_rig_markers_through_retarget_and_sim(face_rig, small_retarget, smooth_poses) -> None:
    q = smooth_poses(120)
    markers = face_rig.fk(q)
    rep = play(markers, 60.0, retarget=small_retarget, source_neutral=face_rig.neutral_sites())
    me = rep.marker_error_mm()
    print({g: round(v, 3) for g, v in me["rms_by_group"].items()})
    assert me["rms_by_group"]["mouth"] < 2.0 and me["rms_by_group"]["brows"] < 1.0
    assert rep.extra["input"] == "markers"


def test_corpus_chain_beats_holding_neutral(tmp_path_factory, small_retarget, face_rig) -> None:
    """Captured corpus markers (head motion, noise, dropouts) -> align -> retarget -> sim: the
    achieved face is closer to the performer's (in rig space) than a rig left at neutral."""
    from nsa.corpus import make_corpus
    from tools.sim_chain import run_chain, to_markdown

    out = make_corpus(tmp_path_factory.mktemp("corpus") / "c", performers=1, takes=1, seed=3,
                      actions=("laugh", "yawn"), workers=1)
    result = run_chain(out, retarget=small_retarget, rig=face_rig)
    assert len(result["rows"]) == 2
    for row in result["rows"]:
        print(row["take"], {g: (round(row["played"][g], 2), round(row["neutral_hold"][g], 2)) for g in row["played"]})
        for g in ("mouth", "jaw", "brows"):
            assert row["played"][g] < row["neutral_hold"][g], (row["take"], g)
        assert row["limit_violations"] == 0 and row["speed_violations"] == 0
    md = to_markdown(result, "test")
    assert "| laugh | 1 |" in md and "| yawn | 1 |" in md


def test_servo_csv_motion(tmp_path: Path) -> None:
    """A servo CSV (nsa.io.servocsv) is a servo trajectory for the rig: servos it leaves out hold
    the rig's neutral; a column that names no servo of the rig is refused."""
    rig = load_rig()
    p = tmp_path / "servo.csv"
    p.write_text("time_s,jaw,lid_l\n" + "".join(f"{k / 30:.6f},0.1,0.5\n" for k in range(10)))
    q, fps, kind, names = load_motion(p, rig)
    assert kind == "servos" and names == () and fps == pytest.approx(30.0) and q.shape == (10, len(rig.servos))
    assert np.all(q[:, rig.servo_names.index("jaw")] == 0.1)
    assert np.all(q[:, rig.servo_names.index("brow_inner_l")] == rig.servo("brow_inner_l").neutral)
    p.write_text("time_s,jaw,lip_up\n0,0,0\n0.1,0,0\n")
    with pytest.raises(InputError, match="unknown servo column.*lip_up"):
        load_motion(p, rig)


def test_bad_motion_shape_is_a_clear_error() -> None:
    with pytest.raises(TargetError, match=r"expected \(T, 18\) servo angles or \(T, 30, 3\) markers"):
        play(np.zeros((10, 5)), 60.0)


def test_real_motion_capture_through_the_chain(shared_data, small_retarget, face_rig) -> None:
    """Real AnimFace capture (41 markers, cm, mapped to the canonical 30) -> retarget -> sim."""
    from tools.sim_chain import run_files

    (row,) = run_files([shared_data / "mocap" / "EyebrowsMoCap.csv"], rig=face_rig, retarget=small_retarget)
    print({g: (round(row["played"][g], 2), round(row["neutral_hold"][g], 2)) for g in row["played"]})
    assert row["played"]["brows"] < 0.7 * row["neutral_hold"]["brows"]  # the exercise moves the brows
    assert all(row["played"][g] <= row["neutral_hold"][g] + 0.05 for g in row["played"])
    assert row["limit_violations"] == 0 and row["speed_violations"] == 0


def test_refine_brings_the_commanded_pose_closer_to_the_markers(face_rig, small_retarget, smooth_poses) -> None:
    """`--refine`: least-squares steps through FK after the RBF lower the retarget's own residual
    (commanded pose's sites vs the warped input markers)."""
    markers = face_rig.fk(smooth_poses(120)[::4]) + 0.3   # off the rig's exact manifold a little
    plain = play(markers, 15.0, retarget=small_retarget, source_neutral=face_rig.neutral_sites())
    refined = play(markers, 15.0, retarget=small_retarget, source_neutral=face_rig.neutral_sites(),
                   refine_steps=3)

    def residual(rep) -> float:
        return float(np.sqrt(np.mean(np.sum((rep.target_sites - rep.input_sites) ** 2, axis=-1))))

    print(f"retarget residual: plain {residual(plain):.3f} mm, refined {residual(refined):.3f} mm")
    assert refined.extra["refine_steps"] == 3
    assert residual(refined) < residual(plain)
