"""A retarget fitted on a lab's reduced marker set: the map reads only those markers, a servo that
moves none of them is held at neutral and named once, and the file records the markers."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from nsa.errors import InputError
from nsa.markers import MARKER_NAMES, indices
from nsa.retarget import Retarget
from sim.rig import fit_retarget

# No lids: lid_l / lid_r move none of these (the brows' and mouth's servos do move some)
NO_LIDS = tuple(n for n in MARKER_NAMES if not n.startswith("LID_") and n != "NT")
HYPER = dict(kernels=("thin_plate_spline",), smoothings=(0.0,), neighbors=(None,), variances=(0.9999,))
SEED = 7


@pytest.fixture(scope="module")
def fits(face_rig):
    print(f"[seed] retarget subset: {SEED}")
    full = fit_retarget(face_rig, n_samples=600, seed=SEED, source_neutral=face_rig.neutral_sites(), **HYPER)
    sub = fit_retarget(face_rig, n_samples=600, seed=SEED, markers=NO_LIDS,
                       source_neutral=face_rig.neutral_sites()[indices(NO_LIDS)], **HYPER)
    return full, sub


def test_servos_without_markers_are_held_at_neutral_and_the_rest_follow(face_rig, fits, caplog) -> None:
    full, sub = fits
    assert sub.servos_without_markers_ == ("lid_l", "lid_r") and full.servos_without_markers_ == ()
    rng = np.random.default_rng(SEED + 1)
    q = face_rig.sample_poses(200, rng)  # held-out poses (another seed than the fits')
    sites = face_rig.fk(q)
    got_full = full.markers_to_servos(sites, space="rig")
    got_sub = sub.markers_to_servos(sites[:, indices(NO_LIDS)], space="rig")
    lids = [face_rig.servo_names.index(n) for n in ("lid_l", "lid_r")]
    np.testing.assert_array_equal(got_sub[:, lids], np.repeat(face_rig.neutral[None, lids], len(q), 0))
    others = [i for i, a in enumerate(full.active_) if a and i not in lids]
    e_full = float(np.median(np.abs(got_full[:, others] - q[:, others])))
    e_sub = float(np.median(np.abs(got_sub[:, others] - q[:, others])))
    print(f"[retarget on {len(NO_LIDS)} markers] median joint error of the other servos: "
          f"full {e_full:.5f} rad, reduced {e_sub:.5f} rad")
    assert e_sub <= 1.5 * e_full + 0.005
    with caplog.at_level(logging.WARNING, logger="nsa.retarget"):
        fit_retarget(face_rig, n_samples=200, seed=SEED, markers=NO_LIDS, **HYPER)
    said = [r.getMessage() for r in caplog.records if "held at neutral" in r.getMessage()]
    assert len(said) == 1 and "lid_l, lid_r" in said[0]


def test_the_file_records_its_markers_and_refuses_others(fits, tmp_path) -> None:
    full, sub = fits
    loaded = Retarget.load(sub.save(tmp_path / "r.npz"))
    assert loaded.markers_ == NO_LIDS and loaded.servos_without_markers_ == ("lid_l", "lid_r")
    neutral = loaded.source_neutral_
    np.testing.assert_array_equal(loaded.markers_to_servos(neutral), sub.markers_to_servos(neutral))
    assert [r["marker"] for r in loaded.marker_report()] == list(NO_LIDS)
    with pytest.raises(InputError, match=f"expected markers of shape \\(T, {len(NO_LIDS)}, 3\\)"):
        loaded.markers_to_servos(np.zeros((2, 30, 3)))
    assert Retarget.load(full.save(tmp_path / "f.npz")).markers_ == MARKER_NAMES


def test_retarget_fit_takes_a_reduced_marker_file(face_rig, tmp_path, capsys) -> None:
    from nsa.cli import main
    from nsa.io.mocap import Motion, write_motion

    q = face_rig.sample_poses(120, np.random.default_rng(SEED))
    sites = face_rig.fk(q)[:, indices(NO_LIDS)]
    path = write_motion(tmp_path / "lab.c3d", Motion(NO_LIDS, sites, 60.0))
    assert main(["retarget", "fit", "-o", str(tmp_path / "r.npz"), "--markers", str(path), "--samples", "200"]) == 0
    out = capsys.readouterr().out
    assert f"servos held at neutral (they move none of the file's {len(NO_LIDS)} markers): lid_l, lid_r" in out
    assert Retarget.load(tmp_path / "r.npz").markers_ == NO_LIDS
    two = tuple(n for n in NO_LIDS if n not in ("FH_L", "FH_R"))  # FH_C and NB: no skull to align on
    write_motion(tmp_path / "two.c3d", Motion(two, face_rig.fk(q)[:, indices(two)], 60.0))
    assert main(["retarget", "fit", "-o", str(tmp_path / "r2.npz"), "--markers", str(tmp_path / "two.c3d"),
                 "--samples", "200"]) != 0
    err = capsys.readouterr().err
    assert "no mapping" in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "r2.npz").exists()


def test_a_model_and_a_retarget_of_other_markers_are_refused_by_name(face_rig, fits, tmp_path) -> None:
    from types import SimpleNamespace

    from nsa.cli import _live_retarget

    full, sub = fits
    model = SimpleNamespace(preprocessor=SimpleNamespace(markers_=NO_LIDS))  # what replay/live read of a bank
    with pytest.raises(InputError, match=r"reads 30 markers but the model gives 25 \(lacking \['NT', 'LID_UP_L'"):
        _live_retarget(model, face_rig.config, str(full.save(tmp_path / "f.npz")))
    with pytest.raises(InputError, match=r"reads 25 markers but the model gives 30 \(lacking \[\], extra \['NT'"):
        sub.check_markers(MARKER_NAMES)


# -- nsa sim play on a reduced set -----------------------------------------------------------------
def _rig_take(face_rig, path, names, n_frames: int = 120):
    """A take the rig can play: FK sites of a smooth path through 4 sampled poses, its ``names``
    markers written to a C3D (the rig's head frame is the capture's)."""
    from nsa.io.mocap import Motion, write_c3d

    key = face_rig.sample_poses(4, np.random.default_rng(SEED))
    t = np.linspace(0, 3, n_frames)
    q = np.stack([np.interp(t, np.arange(4), key[:, j]) for j in range(key.shape[1])], axis=1)
    sites = face_rig.fk(q)
    write_c3d(path, Motion(tuple(names), sites[:, indices(names)], 60.0))
    return sites


def _sim_play(capsys, *args: str) -> dict:
    import json

    from nsa.cli import main

    capsys.readouterr()
    assert main(["sim", "play", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_sim_play_plays_a_reduced_marker_file_with_a_retarget_on_its_markers(face_rig, fits, tmp_path,
                                                                               capsys) -> None:
    full, sub = fits
    _rig_take(face_rig, tmp_path / "full.c3d", MARKER_NAMES)
    _rig_take(face_rig, tmp_path / "sub.c3d", NO_LIDS)
    full.save(tmp_path / "full.npz")
    sub.save(tmp_path / "sub.npz")
    a = _sim_play(capsys, str(tmp_path / "full.c3d"), "--retarget", str(tmp_path / "full.npz"))
    b = _sim_play(capsys, str(tmp_path / "sub.c3d"), "--retarget", str(tmp_path / "sub.npz"))
    ea, eb = a["marker_error_mm"], b["marker_error_mm"]
    with capsys.disabled():
        print(f"[sim play] marker error rms: 30 markers {ea['rms']:.3f} mm, {len(NO_LIDS)} markers {eb['rms']:.3f} "
              f"mm; by group {eb['rms_by_group']}")
    assert b["frames"] == a["frames"] == 120 and not b["limit_violations"] and not b["speed_violations"]
    assert "lids" not in eb["rms_by_group"] and set(eb["rms_by_group"]) == set(ea["rms_by_group"]) - {"lids"}
    # the same bound as the retarget's own on held-out poses (above): the reduced set follows as well
    assert eb["rms"] <= 1.5 * ea["rms"] + 0.5
    # a retarget of other markers is refused by name, in one line, before anything plays
    from nsa.cli import main

    assert main(["sim", "play", str(tmp_path / "sub.c3d"), "--retarget", str(tmp_path / "full.npz")]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"the retarget reads 30 markers but the motion gives {len(NO_LIDS)} (lacking ['NT', 'LID_UP_L'" in err


def test_the_default_retarget_of_a_reduced_set_is_its_own_fit_and_file(face_rig, tmp_path, monkeypatch) -> None:
    """What replay, live, demo and sim play use without --retarget: the rig's fit on the set's
    markers, cached under its own key; the canonical 30 keep the key (and the file) they had."""
    import hashlib
    from pathlib import Path

    import nsa.retarget as rt
    import sim.rig as simrig

    fitted = []

    def small_fit(rig, **kw):  # the real fit, on fewer poses
        fitted.append(kw.get("markers"))
        return fit_retarget(rig, n_samples=200, seed=SEED, **kw, **HYPER)

    monkeypatch.setattr(simrig, "cache_dir", lambda: tmp_path)
    monkeypatch.setattr(simrig, "fit_retarget", small_fit)
    ret = simrig.default_retarget(markers=NO_LIDS)
    assert ret.markers_ == NO_LIDS and fitted == [NO_LIDS]
    assert simrig.default_retarget(markers=NO_LIDS).markers_ == NO_LIDS and len(fitted) == 1  # cached
    assert simrig.default_retarget().markers_ == MARKER_NAMES and fitted[-1] == MARKER_NAMES
    h = hashlib.sha256()  # the key the canonical 30 had before reduced sets got their own
    for p in (face_rig.config.path, simrig.RIG_XML, face_rig.model_path, Path(rt.__file__)):
        h.update(Path(p).read_bytes() if p is not None else b"")
    files = sorted(f.name for f in tmp_path.glob("retarget_*.npz"))
    assert len(files) == 2 and f"retarget_{h.hexdigest()[:16]}.npz" in files


def test_sim_play_takes_a_head_space_file_as_it_is_with_align_none(face_rig, fits, tmp_path, capsys) -> None:
    """No skull marker: read as it is (no alignment), retargeted with no head pose to take out
    (the neck at neutral); it follows as the 30 do. A retarget of such markers was refused
    ("alignment needs at least 3 skull markers"), so replay/live/demo of an align = "none" bank failed."""
    from sim.playback import load_motion

    face = tuple(n for n in MARKER_NAMES if n not in ("FH_L", "FH_C", "FH_R", "NB", "NT"))
    sites = _rig_take(face_rig, tmp_path / "hmc.c3d", face)
    for align in ("none", "skull"):
        (tmp_path / f"{align}.toml").write_text(f'name = "hmc"\npartial = true\nalign = "{align}"\n[markers]\n'
                                                + "".join(f'{n} = "{n}"\n' for n in face))
    m, fps, kind, names = load_motion(tmp_path / "hmc.c3d", face_rig.config, mapping=tmp_path / "none.toml")
    assert (kind, names, fps) == ("markers", face, 60.0)
    np.testing.assert_allclose(m, sites[:, indices(face)], atol=1e-3)  # C3D floats; no transform
    with pytest.raises(InputError, match='align = "none"'):
        load_motion(tmp_path / "hmc.c3d", face_rig.config, mapping=tmp_path / "skull.toml")
    ret = fit_retarget(face_rig, n_samples=600, seed=SEED, markers=face, source_neutral=face_rig.neutral_sites()[
        indices(face)], **HYPER)
    moved, angles = ret.head_pose(m)
    assert moved is m and not angles.any()
    ret.save(tmp_path / "face.npz")
    fits[0].save(tmp_path / "full.npz")
    _rig_take(face_rig, tmp_path / "full.c3d", MARKER_NAMES)
    a = _sim_play(capsys, str(tmp_path / "full.c3d"), "--retarget", str(tmp_path / "full.npz"))
    b = _sim_play(capsys, str(tmp_path / "hmc.c3d"), "--mapping", str(tmp_path / "none.toml"), "--retarget",
                  str(tmp_path / "face.npz"))
    assert b["input_markers"] == list(face) and not b["limit_violations"]
    neck = [i for i, n in enumerate(face_rig.servo_names) if n.startswith("neck_")]
    np.testing.assert_array_equal(ret.markers_to_servos(m)[:, neck], np.broadcast_to(face_rig.neutral[neck],
                                                                                       (len(m), len(neck))))
    assert b["marker_error_mm"]["rms"] <= 1.5 * a["marker_error_mm"]["rms"] + 0.5
    with capsys.disabled():
        print(f"[sim play, align none] marker error rms: 30 markers {a['marker_error_mm']['rms']:.3f} mm, "
              f"{len(face)} head-space markers {b['marker_error_mm']['rms']:.3f} mm")



@pytest.mark.parametrize("skull", [("FH_C",), ("FH_C", "NB")])
def test_a_head_space_set_keeping_one_or_two_skull_markers_retargets_with_no_head_pose(face_rig, skull) -> None:
    """A head-mounted rig with a forehead marker (align = "none" plus 1-2 skull markers) trained, but
    its retarget refused ("alignment needs at least 3 skull markers", C's review): alignment cannot
    fit on fewer than three, so such a set is in head space: fitted, no head pose, the neck at rest."""
    face = tuple(n for n in MARKER_NAMES if n not in ("FH_L", "FH_C", "FH_R", "NB", "NT") or n in skull)
    ret = fit_retarget(face_rig, n_samples=200, seed=SEED, markers=face,
                       source_neutral=face_rig.neutral_sites()[indices(face)], **HYPER)
    assert ret.markers_ == face
    m = face_rig.fk(face_rig.sample_poses(20, np.random.default_rng(SEED)))[:, indices(face)]
    moved, angles = ret.head_pose(m)
    assert moved is m and not angles.any()
    neck = [i for i, n in enumerate(face_rig.servo_names) if n.startswith("neck_")]
    q = ret.markers_to_servos(m)
    np.testing.assert_array_equal(q[:, neck], np.broadcast_to(face_rig.neutral[neck], (len(m), len(neck))))
    full = fit_retarget(face_rig, n_samples=200, seed=SEED, source_neutral=face_rig.neutral_sites(), **HYPER)
    assert full.head_pose(face_rig.fk(face_rig.sample_poses(3, np.random.default_rng(1))))[1].shape == (3, 3)


def test_fit_tracks_pairs_a_tracks_set_with_a_reduced_marker_set(tmp_path, capsys) -> None:
    """`nsa retarget fit-tracks` aligned every marker take on the 30's skull indices: a reduced
    marker set failed. It now goes as `nsa sim play` does: the set's skull markers, its retarget."""
    import csv
    import json

    from nsa.cli import main
    from nsa.corpus import make_corpus

    print("[seed] fit-tracks: corpora seed 3, 2 performers x (laugh, sneeze) x 2 takes")
    common = dict(performers=2, takes=2, seed=3, actions=("laugh", "sneeze"), channel="none", workers=1)
    tracks = make_corpus(tmp_path / "tracks", motion="tracks", **common)
    markers = make_corpus(tmp_path / "markers", **common)
    (markers / "lab.toml").write_text('name = "lab"\npartial = true\n[markers]\n'
                                      + "".join(f'{n} = "{n}"\n' for n in NO_LIDS))
    rows = list(csv.DictReader(open(markers / "manifest.csv")))
    with open(markers / "manifest.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows([{**r, "mapping": "lab.toml"} for r in rows])
    fit = ["retarget", "fit-tracks", str(tracks), str(markers), "--json"]
    capsys.readouterr()
    assert main([*fit, "-o", str(tmp_path / "t.npz")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["takes"] == 8 and out["frames"] > 0
    # a marker retarget of the 30 against the reduced set: one line naming the difference
    from sim.rig import FaceRig, fit_retarget

    fit_retarget(FaceRig.from_xml_path(), n_samples=200, seed=SEED, **HYPER).save(tmp_path / "r30.npz")
    assert main([*fit, "-o", str(tmp_path / "t2.npz"), "--retarget", str(tmp_path / "r30.npz")]) == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"the retarget reads 30 markers but the marker data set gives {len(NO_LIDS)}" in err
