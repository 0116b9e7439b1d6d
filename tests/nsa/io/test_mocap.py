"""Motion import: C3D/TSV/CSV round trips, units, gaps, mappings, resampling, bad files."""

from __future__ import annotations

import ezc3d
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.errors import InputError
from nsa.io.mocap import Motion, read_motion, read_tracks, write_c3d, write_motion
from nsa.prep.markers import fill_gaps, load_mapping, load_markers, resample_frames
from nsa.markers import MARKER_NAMES


@pytest.fixture
def motion(rng: np.random.Generator) -> Motion:
    T = 90
    t = np.arange(T) / 60
    pts = rng.normal(0, 40, (1, 30, 3)) + 5 * np.sin(2 * np.pi * 1.5 * t)[:, None, None] * rng.normal(0, 1, (1, 30, 3))
    pts[10:13, 4] = np.nan  # a 3-frame dropout
    return Motion(MARKER_NAMES, pts, 60.0)


@pytest.mark.parametrize("ext,tol", [(".c3d", 1e-4), (".tsv", 1e-3), (".csv", 1e-4)])
def test_round_trip(tmp_path, motion: Motion, ext: str, tol: float) -> None:
    path = write_motion(tmp_path / f"m{ext}", motion)
    back = read_motion(path)
    assert back.names == motion.names
    assert back.fps == pytest.approx(60.0)
    assert np.array_equal(np.isnan(back.points), np.isnan(motion.points))
    ok = ~np.isnan(motion.points)
    np.testing.assert_allclose(back.points[ok], motion.points[ok], atol=tol)


@pytest.mark.parametrize("units,factor", [("mm", 1.0), ("cm", 10.0), ("m", 1000.0)])
def test_units_declared_in_file(tmp_path, motion: Motion, units: str, factor: float) -> None:
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([60.0])
    c["parameters"]["POINT"]["LABELS"]["value"] = tuple(motion.names)
    c.add_parameter("POINT", "UNITS", units)
    pts = np.ones((4, 30, motion.n_frames))
    pts[:3] = np.transpose(np.nan_to_num(motion.points) / factor, (2, 1, 0))
    c["data"]["points"] = pts
    c.write(str(tmp_path / "u.c3d"))
    back = read_motion(tmp_path / "u.c3d")
    np.testing.assert_allclose(back.points, np.nan_to_num(motion.points), atol=1e-3 * factor)
    text = "# units: cm\ntime_s,A_X,A_Y,A_Z\n0,1,2,3\n0.01,1,2,3\n"
    (tmp_path / "u.csv").write_text(text)
    np.testing.assert_allclose(read_motion(tmp_path / "u.csv").points[0, 0], [10, 20, 30])
    np.testing.assert_allclose(read_motion(tmp_path / "u.csv", units="m").points[0, 0], [1000, 2000, 3000])


def test_gaps_short_filled_long_rejected(motion: Motion) -> None:
    filled = fill_gaps(motion, 5)
    assert np.isfinite(filled.points).all()
    # linear interpolation between the neighbours of the gap
    np.testing.assert_allclose(filled.points[11, 4], (motion.points[9, 4] * 2 + motion.points[13, 4] * 2) / 4,
                               atol=1e-9)
    with pytest.raises(InputError, match=r"NT is missing for 3 frames \(10\.\.12\)"):
        fill_gaps(motion, 2)


def test_all_nan_marker_is_one_line_error(tmp_path, motion: Motion) -> None:
    pts = motion.points.copy()
    pts[:, 7] = np.nan
    path = write_c3d(tmp_path / "dead.c3d", Motion(MARKER_NAMES, pts, 60.0))
    with pytest.raises(InputError) as e:
        load_markers(path)
    msg = str(e.value)
    assert "dead.c3d" in msg and MARKER_NAMES[7] in msg and "all NaN" in msg and "\n" not in msg


def test_empty_csv_is_one_line_error(tmp_path) -> None:
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(InputError) as e:
        read_motion(tmp_path / "empty.csv")
    assert "empty.csv" in str(e.value) and "empty CSV" in str(e.value) and "\n" not in str(e.value)
    (tmp_path / "head.csv").write_text("time_s,A_X,A_Y,A_Z\n")
    with pytest.raises(InputError, match="no data rows"):
        read_motion(tmp_path / "head.csv")


def test_c3d_without_points_is_one_line_error(tmp_path) -> None:
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = np.array([60.0])
    del c["data"]["rotations"]  # ezc3d cannot write an empty rotations block
    c.write(str(tmp_path / "none.c3d"))
    with pytest.raises(InputError) as e:
        read_motion(tmp_path / "none.c3d")
    assert "none.c3d" in str(e.value) and "no 3D points" in str(e.value) and "\n" not in str(e.value)


def test_other_bad_files(tmp_path) -> None:
    (tmp_path / "x.bvh").write_text("")
    with pytest.raises(InputError, match="unknown motion format"):
        read_motion(tmp_path / "x.bvh")
    (tmp_path / "bad.c3d").write_bytes(b"\x00" * 100)
    with pytest.raises(InputError, match="bad.c3d"):
        read_motion(tmp_path / "bad.c3d")
    (tmp_path / "jump.csv").write_text("time_s,A_X,A_Y,A_Z\n0,1,2,3\n0.1,1,2,3\n0.5,1,2,3\n")
    with pytest.raises(InputError, match="evenly"):
        read_motion(tmp_path / "jump.csv")
    (tmp_path / "short.csv").write_text("time_s,A_X,A_Y,A_Z\n0,1,2,3\n0.1,1,2\n")
    with pytest.raises(InputError, match="line 3"):
        read_motion(tmp_path / "short.csv")


def test_mapping_and_missing_markers(tmp_path, motion: Motion) -> None:
    m = load_mapping("animface41")
    assert len(m.markers) == 30 and m.units == "cm"
    renamed = Motion(tuple(m.markers[n] for n in MARKER_NAMES), motion.points, 60.0)
    path = write_motion(tmp_path / "af.c3d", renamed)
    loaded = load_markers(path)  # mapping found automatically from the names
    assert loaded.names == MARKER_NAMES
    ok = ~np.isnan(motion.points)
    np.testing.assert_allclose(loaded.points[ok], motion.points[ok], atol=1e-3)  # C3D says mm
    # canonical names, some missing: the markers it has (a reduced set), when 3 skull markers are among them
    partial = Motion(MARKER_NAMES[:20], motion.points[:, :20], 60.0)
    assert load_markers(write_motion(tmp_path / "p.c3d", partial)).names == MARKER_NAMES[:20]
    partial = Motion(MARKER_NAMES[3:20], motion.points[:, 3:20], 60.0)  # NB, NT: no alignment possible
    with pytest.raises(InputError, match="no mapping"):
        load_markers(write_motion(tmp_path / "p.c3d", partial))
    with pytest.raises(InputError, match="known mappings"):
        load_mapping("nonexistent")



def test_gap_errors_name_the_files_own_marker(tmp_path, motion: Motion) -> None:
    """A capture in another layout with a long dropout: the error names the marker as the file
    calls it (AnimFace's 'Mouth_Up'), not only by the canonical name its owner never used."""
    m = load_mapping("animface41")
    pts = motion.points.copy()
    pts[20:60, MARKER_NAMES.index("UL_C")] = np.nan  # 40 frames, above 0.25 s at 60 fps
    path = write_motion(tmp_path / "af.c3d", Motion(tuple(m.markers[n] for n in MARKER_NAMES), pts, 60.0))
    with pytest.raises(InputError, match=r"marker UL_C \('Mouth_Up' in the file\) is missing for 40 frames"):
        load_markers(path)
    pts[:, MARKER_NAMES.index("UL_C")] = np.nan
    path = write_motion(tmp_path / "af.c3d", Motion(tuple(m.markers[n] for n in MARKER_NAMES), pts, 60.0))
    with pytest.raises(InputError, match=r"marker UL_C \('Mouth_Up' in the file\) has no valid samples"):
        load_markers(path)
    with pytest.raises(InputError, match=r"marker NT is missing for 3 frames"):  # canonical files: as before
        fill_gaps(motion, 2, {n: n for n in MARKER_NAMES})

def test_resample_preserves_smooth_motion() -> None:
    t100 = np.arange(300) / 100
    x = np.sin(2 * np.pi * 1.3 * t100)[:, None]
    y = resample_frames(x, 100, 60)
    t60 = np.arange(y.shape[0]) / 60
    assert t60[-1] <= t100[-1] + 1e-9 and y.shape[0] == 180
    np.testing.assert_allclose(y[:, 0], np.sin(2 * np.pi * 1.3 * t60), atol=2e-3)


def test_generic_tracks(tmp_path) -> None:
    (tmp_path / "bs.csv").write_text("time_s,jawOpen,smile\n0,0.1,0.2\n0.02,0.3,0.4\n0.04,,0.5\n")
    tr = read_tracks(tmp_path / "bs.csv")
    assert tr.names == ("jawOpen", "smile") and tr.fps == pytest.approx(50)
    assert np.isnan(tr.values[2, 0])
    with pytest.raises(InputError, match="missing column"):
        read_tracks(tmp_path / "bs.csv", columns=["blink"])


def test_frames_missing_from_time_s_become_gaps(tmp_path) -> None:
    """An ARKit or optical export timed by time_s that dropped frames (steps of 2 and 3 frames at
    60 fps): the rows go back on their frame grid with NaN in the holes, which the import chain
    interpolates; the rate is still the usual step's. A step of 1.5 frames is still refused."""
    from nsa.prep.tracks import load_tracks

    t = np.arange(120) / 60
    keep = np.setdiff1d(np.arange(120), [30, 70, 71])
    jaw = 0.5 + 0.4 * np.sin(2 * np.pi * t)
    rows = "".join(f"{t[i]:.5f},{jaw[i]:.6f},0.2\n" for i in keep)
    (tmp_path / "arkit.csv").write_text("time_s,jawOpen,eyeBlinkLeft\n" + rows)
    tr = read_tracks(tmp_path / "arkit.csv")
    assert tr.fps == 60 and tr.values.shape == (120, 2)
    assert np.isnan(tr.values[[30, 70, 71], 0]).all() and np.isfinite(np.delete(tr.values[:, 0], [30, 70, 71])).all()
    filled = load_tracks(tmp_path / "arkit.csv")
    np.testing.assert_allclose(filled.values[:, 0], jaw, atol=0.01)  # one frame off would be 0.04
    marker_rows = "".join(f"{t[i]:.5f},{jaw[i]:.4f},2,3\n" for i in keep)
    (tmp_path / "m.csv").write_text("time_s,A_X,A_Y,A_Z\n" + marker_rows)
    m = read_motion(tmp_path / "m.csv")
    assert m.fps == 60 and m.n_frames == 120 and np.isnan(m.points[30, 0]).all()
    (tmp_path / "half.csv").write_text("time_s,A_X,A_Y,A_Z\n0,1,2,3\n0.1,1,2,3\n0.2,1,2,3\n0.35,1,2,3\n")
    with pytest.raises(InputError, match="evenly"):
        read_motion(tmp_path / "half.csv")


def test_qualisys_tsv_without_frame_columns(tmp_path) -> None:
    """Older QTM exports: header block, then bare X Y Z triples; 0 0 0 marks an unseen marker."""
    text = ("NO_OF_FRAMES\t3\nNO_OF_CAMERAS\t6\nNO_OF_MARKERS\t2\nFREQUENCY\t120\nNO_OF_ANALOG\t0\n"
            "ANALOG_FREQUENCY\t0\nDESCRIPTION\t--\nTIME_STAMP\t2009-03-01, 10:00\nDATA_INCLUDED\t3D\n"
            "MARKER_NAMES\tA\tB\n"
            "1.0\t2.0\t3.0\t4.0\t5.0\t6.0\n1.5\t2.5\t3.5\t0.000\t0.000\t0.000\n2.0\t3.0\t4.0\t4.0\t5.0\t6.0\n")
    (tmp_path / "old.tsv").write_text(text)
    m = read_motion(tmp_path / "old.tsv")
    assert m.names == ("A", "B") and m.fps == 120 and m.points.shape == (3, 2, 3)
    assert np.isnan(m.points[1, 1]).all() and np.isfinite(m.points[1, 0]).all()
    np.testing.assert_allclose(m.points[2, 0], [2, 3, 4])
    (tmp_path / "nofreq.tsv").write_text("MARKER_NAMES\tA\n1\t2\t3\n")
    with pytest.raises(InputError, match="FREQUENCY"):
        read_motion(tmp_path / "nofreq.tsv")


@settings(derandomize=True, max_examples=40, deadline=None)
@given(gaps=st.lists(st.tuples(st.integers(0, 29), st.integers(1, 199), st.integers(1, 6)), max_size=8))
def test_fill_gaps_only_touches_missing_samples(gaps) -> None:
    rng = np.random.default_rng(len(gaps))
    truth = np.cumsum(rng.normal(0, 0.3, (200, 30, 3)), axis=0)
    pts = truth.copy()
    for j, s, n in gaps:
        pts[s:s + n, j] = np.nan
    missing = np.isnan(pts)
    filled = fill_gaps(Motion(MARKER_NAMES, pts, 60.0), 48)  # 8 gaps x 6 frames may chain
    assert np.isfinite(filled.points).all()
    np.testing.assert_array_equal(filled.points[~missing], truth[~missing])
    # interpolated values stay within the range of the samples around each gap
    lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
    assert (filled.points >= lo - 1e-9).all() and (filled.points <= hi + 1e-9).all()


def test_skull_marker_lost_during_head_jerk_is_filled_rigidly(tmp_path) -> None:
    from scipy.spatial.transform import Rotation

    from nsa.prep.markers import fill_rigid_gaps
    from nsa.prep.headframe import CANONICAL_FACE

    T = 60
    angles = np.deg2rad(20) * np.sin(np.linspace(0, np.pi, T)) ** 2  # a fast nod
    R = Rotation.from_euler("x", angles[:, None]).as_matrix()
    truth = np.einsum("tij,mj->tmi", R, CANONICAL_FACE) + np.array([0, 1600, 0])
    pts = truth.copy()
    nb = MARKER_NAMES.index("NB")
    pts[20:28, nb] = np.nan
    rigid = fill_rigid_gaps(Motion(MARKER_NAMES, pts, 60.0))
    linear = fill_gaps(Motion(MARKER_NAMES, pts, 60.0), 15)
    err_rigid = np.abs(rigid.points[20:28, nb] - truth[20:28, nb]).max()
    err_linear = np.abs(linear.points[20:28, nb] - truth[20:28, nb]).max()
    print(f"NB lost for 8 frames of a 20 deg nod: rigid fill {err_rigid:.2e} mm, linear {err_linear:.2f} mm")
    assert err_rigid < 1e-6 and err_linear > 0.5
    # load_markers uses the rigid fill for skull markers
    path = write_c3d(tmp_path / "nod.c3d", Motion(MARKER_NAMES, pts, 60.0))
    np.testing.assert_allclose(load_markers(path).points[20:28, nb], truth[20:28, nb], atol=1e-3)


@settings(derandomize=True, max_examples=20, deadline=None)
@given(fps_from=st.sampled_from([30.0, 50.0, 59.94, 100.0, 120.0, 200.0, 250.0]),
       fps_to=st.sampled_from([30.0, 60.0, 100.0]), speed=st.floats(-50, 50))
def test_resampling_keeps_steady_motion(fps_from: float, fps_to: float, speed: float) -> None:
    """A marker moving at constant speed (mm/s) stays on its line, ends included, within 0.1 mm."""
    t = np.arange(int(3 * fps_from)) / fps_from
    x = np.stack([10 + speed * t, -speed * t, np.full_like(t, 3.0)], axis=1)[:, None]  # (T, 1, 3)
    y = resample_frames(x, fps_from, fps_to)
    t2 = np.arange(y.shape[0]) / fps_to
    assert t2[-1] <= t[-1] + 1e-9 and t2[-1] > t[-1] - 1 / fps_to
    expected = np.stack([10 + speed * t2, -speed * t2, np.full_like(t2, 3.0)], axis=1)[:, None]
    np.testing.assert_allclose(y, expected, atol=0.1 * max(1.0, abs(speed) / 20))


def test_c3d_with_more_than_255_labels(tmp_path, rng: np.random.Generator) -> None:
    names = tuple(f"M{i:03d}" for i in range(300))  # C3D splits these over LABELS and LABELS2
    m = Motion(names, rng.normal(0, 50, (4, 300, 3)), 100.0)
    back = read_motion(write_c3d(tmp_path / "many.c3d", m))
    assert back.names == names
    np.testing.assert_allclose(back.points, m.points, atol=1e-4)


def test_mapping_files_are_read_strictly(tmp_path) -> None:
    """config/mappings files go through nsa.config: a misspelt marker or key names the closest."""
    text = (tmp_path / "m.toml")
    text.write_text('name = "x"\npartial = true\n[markers]\nFH_LL = "a"\n')
    with pytest.raises(InputError, match=r"markers\.FH_LL: unknown key; did you mean 'FH_L'"):
        load_mapping(text)
    text.write_text('name = "x"\npartail = true\n[markers]\nFH_L = "a"\n')
    with pytest.raises(InputError, match="did you mean 'partial'"):
        load_mapping(text)
    text.write_text('units = "inch"\npartial = true\n[markers]\nFH_L = "a"\n')
    with pytest.raises(InputError, match=r"units: expected one of 'mm', 'cm', 'm'"):
        load_mapping(text)
    text.write_text('partial = true\n[markers]\nFH_L = "a"\n')
    m = load_mapping(text)
    assert m.name == "m" and m.markers == {"FH_L": "a"} and m.partial and m.units is None


def test_unmapped_csv_says_how_to_read_it_as_tracks(tmp_path) -> None:
    """EMA sensors as NAME_x/_y/_z columns with no kind: they read as 8 markers no mapping fits;
    the error names the file's markers and the manifest's kind column, not only 'pass a mapping'."""
    rows = "".join(f"{i / 100:.2f}," + ",".join(["1.0"] * 6) + "\n" for i in range(20))
    (tmp_path / "ema.csv").write_text("time_s,TT_x,TT_y,TT_z,JAW_x,JAW_y,JAW_z\n" + rows)
    with pytest.raises(InputError, match=r"fits the file's \['JAW', 'TT'\]; pass a mapping file.*kind column to tracks"):
        load_markers(tmp_path / "ema.csv")
    m = read_motion(tmp_path / "ema.csv")
    with pytest.raises(InputError) as e:  # a C3D cannot hold tracks: no such advice
        load_markers(write_c3d(tmp_path / "ema.c3d", m))
    assert "fits the file's" in str(e.value) and "kind" not in str(e.value)


def test_a_face_in_cm_read_as_mm_is_warned_about_despite_head_travel(tmp_path, caplog) -> None:
    """A CSV in cm with no unit anywhere is read as mm. Its face is 15 units tall, but the head
    moving 40 cm in the capture volume spans 40+ units, so a check on the take's whole range
    passed it silently; the check is on one frame's face. A face in mm that travels is quiet."""
    import logging

    from nsa.prep.headframe import CANONICAL_FACE

    T = 120
    travel = np.linspace(0, 400, T)[:, None, None] * np.array([1.0, 0.0, 0.0])
    for name, face, warned in (("cm.csv", CANONICAL_FACE / 10 + travel / 10, True),
                               ("mm.csv", CANONICAL_FACE + travel, False)):
        header = "time_s," + ",".join(f"{n}_{a}" for n in MARKER_NAMES for a in "XYZ")
        rows = [f"{k / 60:.5f}," + ",".join(f"{v:.4f}" for v in face[k].reshape(-1)) for k in range(T)]
        (tmp_path / name).write_text("\n".join([header, *rows]) + "\n")
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            load_markers(tmp_path / name)
        msgs = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
        assert bool(msgs) == warned, msgs
        if warned:
            assert "the face measures 15.2 mm" in msgs[0] and "declare none, so mm" in msgs[0]


def test_time_in_milliseconds_is_refused_not_resampled(tmp_path) -> None:
    """An export whose time column is in ms (0, 16.667, 33.333, ...) read as seconds is 0.06
    frames per second: 2 s of capture became 2000 s (120 000 frames) at 60 fps. Now one error."""
    rows = "".join(f"{k * 1000 / 60:.3f},{0.1 * (k % 7):.2f}\n" for k in range(120))
    (tmp_path / "ms.csv").write_text("time,jawOpen\n" + rows)
    with pytest.raises(InputError, match=r"time_s: time_s steps by 16.667 per frame.*milliseconds"):
        read_tracks(tmp_path / "ms.csv")
    (tmp_path / "m.csv").write_text("time,A_X,A_Y,A_Z\n" + "".join(f"{k * 1000 / 60:.3f},1,2,3\n" for k in range(9)))
    with pytest.raises(InputError, match="milliseconds"):
        read_motion(tmp_path / "m.csv")
    (tmp_path / "s.csv").write_text("time,jawOpen\n" + "".join(f"{k / 60:.5f},0.1\n" for k in range(9)))
    assert read_tracks(tmp_path / "s.csv").fps == 60


def test_vicon_subject_prefixes_are_dropped(tmp_path, motion: Motion) -> None:
    """Vicon Nexus writes 'Jo:FH_L' for subject Jo's markers (and '*3' for an unlabelled one): the
    prefix goes, so the markers (or one mapping file for all performers) match; two subjects in
    one file keep their labels."""
    labels = tuple(f"Jo:{n}" for n in MARKER_NAMES)
    pts = np.concatenate([motion.points, motion.points[:, :1] + 50], axis=1)
    path = write_c3d(tmp_path / "vicon.c3d", Motion(labels + ("*3",), pts, 60.0))
    loaded = load_markers(path)
    assert loaded.names == MARKER_NAMES
    two = tuple(f"{'Jo' if i % 2 else 'Al'}:{n}" for i, n in enumerate(MARKER_NAMES))
    assert read_motion(write_c3d(tmp_path / "two.c3d", Motion(two, motion.points, 60.0))).names == two
