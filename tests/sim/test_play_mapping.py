"""`nsa sim play` and `nsa retarget fit --markers` read a capture in the user's own marker layout
through --mapping (a .toml anywhere, not only config/mappings) and --units, as a data set
manifest's mapping and units columns do; a mapping or units that cannot apply is a one-line error."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nsa.cli import main
from nsa.io.mocap import Motion, write_marker_csv
from nsa.markers import MARKER_NAMES
from nsa.retarget import Retarget


def _lab_mapping(path: Path, names: tuple[str, ...] = MARKER_NAMES, partial: bool = False) -> Path:
    """The user's layout: every canonical marker under a lab name, no units line (the CLI gives them)."""
    path.write_text(f'name = "lab"\npartial = {"true" if partial else "false"}\n\n[markers]\n'
                    + "".join(f'{n} = "lab_{n.lower()}"\n' for n in names))
    return path


@pytest.fixture()
def takes(tmp_path: Path, face_rig) -> dict[str, Path]:
    """One jaw-opening take and a rest recording, each written twice: canonical names in mm, and
    the lab's names in cm (a CSV with no units line, as many exports are)."""
    q = np.repeat(face_rig.neutral[None], 30, axis=0)
    q[:, face_rig.servo_names.index("jaw")] = np.linspace(0.02, 0.3, 30)
    rest = np.repeat(face_rig.neutral[None], 3, axis=0)
    lab = tuple(f"lab_{n.lower()}" for n in MARKER_NAMES)
    out = {}
    for name, pose in (("take", q), ("rest", rest)):
        pts = face_rig.fk(pose)
        write_marker_csv(tmp_path / f"{name}.csv", Motion(MARKER_NAMES, pts, 60.0))
        lines = ["time_s," + ",".join(f"{n}_{a}" for n in lab for a in "XYZ")]
        lines += [f"{t / 60:.6f}," + ",".join(f"{v:.6f}" for v in (pts[t] / 10).ravel()) for t in range(len(pts))]
        (tmp_path / f"{name}_lab.csv").write_text("\n".join(lines) + "\n")
        out[name], out[f"{name}_lab"] = tmp_path / f"{name}.csv", tmp_path / f"{name}_lab.csv"
    (tmp_path / "maps").mkdir()  # the user's own folder, not config/mappings
    out["mapping"] = _lab_mapping(tmp_path / "maps" / "lab.toml")
    return out


def test_sim_play_reads_the_users_layout_as_the_canonical_file(takes, tmp_path, capsys, caplog,
                                                               small_retarget) -> None:
    small_retarget.save(tmp_path / "ret.npz")
    base = ["--retarget", str(tmp_path / "ret.npz"), "--json"]
    assert main(["sim", "play", str(takes["take"]), "--neutral", str(takes["rest"]), *base]) == 0
    canonical = json.loads(capsys.readouterr().out)
    # The lab file without its mapping: nothing in config/mappings fits it.
    assert main(["sim", "play", str(takes["take_lab"]), *base]) == 1
    assert "no mapping in" in capsys.readouterr().err
    lab_args = ["--mapping", str(takes["mapping"]), "--units", "cm"]
    assert main(["sim", "play", str(takes["take_lab"]), "--neutral", str(takes["rest_lab"]), *lab_args, *base]) == 0
    lab = json.loads(capsys.readouterr().out)
    assert lab["input"] == "markers" and lab["frames"] == canonical["frames"] == 30
    # Same face in, same servo motion out (the cm file carries 6 decimals: 1e-5 mm)
    assert lab["marker_error_mm"]["rms"] == pytest.approx(canonical["marker_error_mm"]["rms"], abs=1e-3)
    assert lab["tracking_mm"]["rms"] == pytest.approx(canonical["tracking_mm"]["rms"], abs=1e-3)
    assert not [r for r in caplog.records if "implausible" in r.getMessage()]
    # Read as mm (wrong units), the face is a tenth of its size (the warp from the performer's own
    # neutral still maps it onto the rig), and the reader says so: --units reached it.
    assert main(["sim", "play", str(takes["take_lab"]), "--mapping", str(takes["mapping"]), "--units", "mm",
                 "--neutral", str(takes["rest_lab"]), *base]) == 0
    capsys.readouterr()
    said = [r.getMessage() for r in caplog.records if "implausible" in r.getMessage()]
    assert len(said) == 2 and "take_lab.csv" in said[0] and "rest_lab.csv" in said[1], said


def test_retarget_fit_aims_at_the_users_layout(takes, tmp_path, capsys) -> None:
    fit = ["retarget", "fit", "--samples", "200", "--json"]
    assert main([*fit, "-o", str(tmp_path / "a.npz"), "--markers", str(takes["take"])]) == 0
    assert main([*fit, "-o", str(tmp_path / "b.npz"), "--markers", str(takes["take_lab"]),
                 "--mapping", str(takes["mapping"]), "--units", "cm"]) == 0
    capsys.readouterr()
    a, b = Retarget.load(tmp_path / "a.npz"), Retarget.load(tmp_path / "b.npz")
    np.testing.assert_allclose(b.source_neutral_, a.source_neutral_, atol=1e-3)
    assert main([*fit, "-o", str(tmp_path / "c.npz"), "--mapping", str(takes["mapping"])]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--markers" in err


def _one_line_error(args: list[str], capsys) -> str:
    assert main(args) == 1
    err = capsys.readouterr().err
    assert err.startswith("nsa: error:") and err.count("\n") == 1, err
    return err


def test_a_mapping_that_does_not_fit_is_one_line(takes, tmp_path, capsys) -> None:
    play = ["sim", "play", str(takes["take_lab"])]
    err = _one_line_error([*play, "--mapping", str(tmp_path / "nope.toml")], capsys)
    assert "mapping not found" in err and "nope.toml" in err
    # a mapping of another lab's names: the markers it needs are named
    other = tmp_path / "other.toml"
    other.write_text(_lab_mapping(tmp_path / "o.toml").read_text().replace('"lab_jaw_l"', '"LJaw"'))
    err = _one_line_error([*play, "--mapping", str(other), "--units", "cm"], capsys)
    assert "LJaw" in err and "lacks" in err
    # a partial mapping plays on its markers, through the rig's retarget fitted on them (it was refused
    # before reduced sets played: tests/sim/test_retarget_subset.py)
    partial = _lab_mapping(tmp_path / "partial.toml", tuple(n for n in MARKER_NAMES if n != "JAW_L"), partial=True)
    capsys.readouterr()
    assert main([*play, "--mapping", str(partial), "--units", "cm", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["input_markers"] == [n for n in MARKER_NAMES if n != "JAW_L"]
    # a servo trajectory takes no marker layout
    servo = tmp_path / "servo.csv"
    servo.write_text("time_s,jaw\n0,0\n0.1,0\n")
    err = _one_line_error(["sim", "play", str(servo), "--units", "cm"], capsys)
    assert "servo trajectory" in err and "--units" in err
    tracks = tmp_path / "tracks.csv"  # nor does a tracks file
    tracks.write_text("# kind: tracks\ntime_s,jawOpen\n" + "".join(f"{k / 60:.6f},0.2\n" for k in range(30)))
    err = _one_line_error(["sim", "play", str(tracks), "--mapping", str(takes["mapping"])], capsys)
    assert "tracks file" in err and "--mapping" in err
    with pytest.raises(SystemExit):  # argparse: mm, cm or m
        main([*play, "--units", "inch"])
