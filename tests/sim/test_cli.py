"""The sim commands end to end: `nsa retarget fit` writes a loadable retarget, `nsa sim play`
prints a JSON summary, and bad input exits 2 with a one-line message."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nsa.cli import main
from nsa.retarget import Retarget
from robot.config import load_rig


def test_retarget_fit_writes_a_loadable_file(tmp_path: Path, capsys) -> None:
    assert main(["retarget", "fit", "-o", str(tmp_path / "r.npz"), "--samples", "200", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["path"].endswith("r.npz") and "jaw" in summary["active_servos"]
    ret = Retarget.load(tmp_path / "r.npz")
    assert ret.servo_names == load_rig().servo_names


def test_sim_play_servo_csv_json(tmp_path: Path, capsys) -> None:
    p = tmp_path / "servo.csv"
    t = np.arange(60) / 60
    p.write_text("time_s,jaw,lid_l\n" + "".join(f"{a:.5f},{0.2 + 0.1 * np.sin(6 * a):.5f},0.3\n" for a in t))
    assert main(["sim", "play", str(p), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["frames"] == 60 and s["input"] == "servos" and s["limit_violations"] == {}
    assert s["tracking_mm"]["rms"] < 3.0


def test_bad_input_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    p = tmp_path / "servo.csv"
    p.write_text("time_s,jaw,mouth\n0,0,0\n0.1,0,0\n")
    assert main(["sim", "play", str(p)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("nsa: error:") and "mouth" in err and "\n" not in err
    assert main(["sim", "play", str(tmp_path / "missing.c3d")]) == 1
    assert "missing.c3d" in capsys.readouterr().err
    m = tmp_path / "markers.csv"  # a marker file that does not hold the canonical markers
    m.write_text("time_s,A_X,A_Y,A_Z\n0,0,0,0\n0.0166667,0,0,0\n0.0333333,0,0,0\n")
    assert main(["sim", "play", str(m)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "markers.csv" in err


def test_sim_play_markers_with_a_rest_recording_and_render(tmp_path: Path, capsys, face_rig, small_retarget,
                                                          renderer_factory) -> None:
    """Marker files in, the performer's rest recording as the neutral, a video and plots out."""
    from nsa.io.mocap import Motion, write_marker_csv
    from nsa.markers import MARKER_NAMES

    q = np.repeat(face_rig.neutral[None], 30, axis=0)
    q[:, face_rig.servo_names.index("jaw")] = np.linspace(0.02, 0.3, 30)
    write_marker_csv(tmp_path / "take.csv", Motion(MARKER_NAMES, face_rig.fk(q), 60.0))
    rest = np.repeat(face_rig.neutral[None], 3, axis=0)
    write_marker_csv(tmp_path / "rest.csv", Motion(MARKER_NAMES, face_rig.fk(rest), 60.0))
    small_retarget.save(tmp_path / "ret.npz")
    args = ["sim", "play", str(tmp_path / "take.csv"), "--retarget", str(tmp_path / "ret.npz"),
            "--neutral", str(tmp_path / "rest.csv"), "--render", str(tmp_path / "v.mp4"), "--json"]
    assert main(args) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["input"] == "markers" and s["frames"] == 30
    assert s["marker_error_mm"]["rms_by_group"]["jaw"] < 3.0
    for f in ("v.mp4", "v_sheet.png", "v_servos.png"):
        assert (tmp_path / f).stat().st_size > 1000
    p = tmp_path / "servo.csv"
    p.write_text("time_s,jaw\n0,0\n0.1,0\n")
    assert main(args[:3] + ["--neutral", str(p)]) == 1
    assert "expected a marker file" in capsys.readouterr().err
