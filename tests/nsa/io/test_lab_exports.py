"""The exports labs hand a user: Vicon Nexus CSV, OptiTrack Motive CSV (1.2x) and TRC, read through
``read_motion`` (a .csv told apart by its first line). Each file here is written in the export's
own layout (header rows, sections, columns that are no marker positions), values in Python's
shortest repr, so a reader that keeps every digit gives the written float64 back exactly."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nsa.errors import InputError
from nsa.io.mocap import Motion, read_motion
from nsa.markers import MARKER_NAMES

SCALE = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


def _cell(v: float, scale: float) -> str:
    return "" if v != v else repr(float(v) / scale)


def write_vicon(path: Path, m: Motion, *, subject: str = "Lab01", first: int = 101, units: str = "mm",
                devices: bool = False) -> Path:
    """Nexus's CSV: an optional Devices section first, then Trajectories (rate line with trailing
    commas, Subject:Marker names over X/Y/Z, roles, units), a Model Outputs section after."""
    s, out = SCALE[units], []
    if devices:
        out += ["Devices", "1000", ",,Force Plate 1 - Force,,", "Frame,Sub Frame,Fx,Fy,Fz", ",,N,N,N"]
        out += [f"{first + k // 10},{k % 10},0.5,0.25,{700 + k}" for k in range(20)] + [""]
    names = [f"{subject}:{n}" if subject else n for n in m.names]
    out += ["Trajectories", f"{m.fps:g},,,", ",," + ",".join(f"{n},," for n in names),
            "Frame,Sub Frame," + ",".join("X,Y,Z" for _ in names) + ",", ",," + ",".join(units for _ in range(3 * len(names))) + ","]
    for k in range(m.n_frames):
        out.append(f"{first + k},0," + ",".join(_cell(v, s) for v in m.points[k].reshape(-1).tolist()) + ",")
    out += ["", "Model Outputs", f"{m.fps:g}", f",,{subject}:LAnkleAngles,,", "Frame,Sub Frame,X,Y,Z", ",,deg,deg,deg",
            f"{first},0,1,2,3"]
    path.write_text("\n".join(out) + "\n")
    return path


def write_motive(path: Path, m: Motion, *, asset: str = "Face", units: str = "Millimeters",
                 extras: bool = False, type_col: int = 1) -> Path:
    """Motive 1.23's CSV: key/value line 1, a blank line, Type / Name / ID / component / axis rows.
    ``extras``: a rigid body (rotation, position, mean error), its rigid-body markers with their
    quality, and an unlabeled marker, between the labelled markers."""
    s = {"Millimeters": 1.0, "Meters": 1000.0, "Centimeters": 10.0}[units]
    cols: list[tuple[str, str, str, str, Callable[[int], str]]] = []  # type, name, component, axis, cell
    for j, n in enumerate(m.names):
        for a, axis in enumerate("XYZ"):
            cols.append(("Marker", f"{asset}:{n}", "Position", axis, lambda k, j=j, a=a: _cell(m.points[k, j, a], s)))
        if extras and j == 3:
            cols += [("Rigid Body", "Head", "Rotation", x, lambda k: "0.1") for x in "XYZW"]
            cols += [("Rigid Body", "Head", "Position", x, lambda k: "55.5") for x in "XYZ"]
            cols += [("Rigid Body", "Head", "Mean Marker Error", "", lambda k: "0.0003")]
            cols += [("Rigid Body Marker", "Head:Marker1", "Position", x, lambda k: "9.25") for x in "XYZ"]
            cols += [("Rigid Body Marker", "Head:Marker1", "Marker Quality", "", lambda k: "1")]
            cols += [("Marker", "Unlabeled 1000", "Position", x, lambda k: "" if k % 2 else "3.5") for x in "XYZ"]
    lead = ["", ""] if type_col == 1 else ["", ""]
    label = (lambda t: ["", t]) if type_col == 1 else (lambda t: [t, ""])
    out = [f"Format Version,1.23,Take Name,S_04,Take Notes,,Capture Frame Rate,{m.fps:.6f},Export Frame Rate,"
           f"{m.fps:.6f},Capture Start Time,2023-06-02 12.09.45.344 PM,Capture Start Frame,246045,Total Frames "
           f"in Take,{m.n_frames},Total Exported Frames,{m.n_frames},Rotation Type,Quaternion,Length Units,{units},"
           "Coordinate Space,Global", "",
           ",".join(label("Type") + [c[0] for c in cols]), ",".join(label("Name") + [c[1] for c in cols]),
           ",".join(label("ID") + [str(i // 3 + 1) for i in range(len(cols))]),
           ",".join(lead + [c[2] for c in cols]), ",".join(["Frame", "Time (Seconds)"] + [c[3] for c in cols])]
    for k in range(m.n_frames):
        out.append(f"{k},{k / m.fps:.6f}," + ",".join(c[4](k) for c in cols))
    path.write_text("\n".join(out) + "\n")
    return path


def write_trc(path: Path, m: Motion, *, units: str = "mm", frames: int | None = None, first: int = 1,
              gap: str = "", pad: bool = True) -> Path:
    """TRC as OpenSim writes it: tab-separated, header keys and values, names each over three cells
    (``pad=False``: each name once, in order, as some exporters write it); a gap is ``gap`` (empty,
    or the NaN some writers put)."""
    s = SCALE[units]
    n = m.n_frames if frames is None else frames
    out = [f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
           "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
           f"{m.fps:.2f}\t{m.fps:.2f}\t{n}\t{len(m.names)}\t{units}\t{m.fps:.2f}\t{first}\t{n}",
           "Frame#\tTime\t" + "\t".join(f"{name}\t\t" if pad else name for name in m.names),
           "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(len(m.names))), ""]
    for k in range(m.n_frames):
        out.append(f"{first + k}\t{k / m.fps:.6f}\t" + "\t".join(_cell(v, s) or gap for v in m.points[k].reshape(-1).tolist()))
    path.write_text("\n".join(out) + "\n")
    return path


WRITERS = {"vicon.csv": write_vicon, "motive.csv": write_motive, "take.trc": write_trc}


@pytest.fixture
def motion(rng: np.random.Generator) -> Motion:
    pts = rng.normal(0, 60, (1, 30, 3)) + rng.normal(0, 2, (40, 30, 3))
    pts[5:8, 4] = np.nan  # an occluded marker: the exports write empty fields
    pts[20, 29] = np.nan
    return Motion(MARKER_NAMES, pts, 120.0)


def _same(back: Motion, m: Motion, rtol: float = 0.0) -> None:
    assert back.names == m.names
    assert back.fps == m.fps
    assert np.array_equal(np.isnan(back.points), np.isnan(m.points))
    ok = ~np.isnan(m.points)
    if rtol:
        np.testing.assert_allclose(back.points[ok], m.points[ok], rtol=rtol, atol=0)
    else:
        assert np.array_equal(back.points[ok], m.points[ok])


@pytest.mark.parametrize("name", list(WRITERS))
def test_each_export_gives_the_markers_rate_and_gaps_back_exactly(tmp_path, motion, name) -> None:
    back = read_motion(WRITERS[name](tmp_path / name, motion))
    _same(back, motion)
    assert back.source_units == "mm"


@pytest.mark.parametrize("units", ["m", "cm"])
def test_other_length_units_come_back_in_mm(tmp_path, motion, units) -> None:
    _same(read_motion(write_vicon(tmp_path / "v.csv", motion, units=units)), motion, 1e-9)
    _same(read_motion(write_trc(tmp_path / "t.trc", motion, units=units)), motion, 1e-9)
    motive = {"m": "Meters", "cm": "Centimeters"}[units]
    back = read_motion(write_motive(tmp_path / "o.csv", motion, units=motive))
    _same(back, motion, 1e-9)
    assert back.source_units == units


def test_a_vicon_file_with_a_devices_section_first_and_frames_from_101(tmp_path, motion) -> None:
    """The force plate's 1000 Hz rows and the Model Outputs after are skipped by their section title;
    the first frame number (101) is time zero."""
    back = read_motion(write_vicon(tmp_path / "v.csv", motion, devices=True, first=101))
    _same(back, motion)


def test_vicon_frames_missing_in_between_are_gaps(tmp_path, motion) -> None:
    path = write_vicon(tmp_path / "v.csv", motion, first=1)
    lines = path.read_text().splitlines()
    row = next(i for i, line in enumerate(lines) if line.startswith("11,0,"))
    path.write_text("\n".join(lines[:row] + lines[row + 1:]) + "\n")
    back = read_motion(path)
    assert back.n_frames == motion.n_frames and np.isnan(back.points[10]).all()
    keep = np.ones(motion.n_frames, bool)
    keep[10] = False
    _same(replace(back, points=back.points[keep]), replace(motion, points=motion.points[keep]))


@pytest.mark.parametrize("type_col", [0, 1])
def test_a_motive_file_with_a_rigid_body_and_unlabeled_markers(tmp_path, motion, type_col) -> None:
    """Rigid body rotation/position/error, rigid-body markers and an unlabeled marker sit among the
    labelled markers: only the labelled Marker positions are read, the Face: prefix dropped."""
    back = read_motion(write_motive(tmp_path / "o.csv", motion, extras=True, type_col=type_col))
    _same(back, motion)


def test_a_motive_file_without_length_units_needs_them_given(tmp_path, motion) -> None:
    path = write_motive(tmp_path / "o.csv", motion)
    path.write_text(path.read_text().replace(",Length Units,Millimeters", ""))
    with pytest.raises(InputError, match="states no length units; give them") as e:
        read_motion(path)
    assert "o.csv" in str(e.value) and "\n" not in str(e.value)
    _same(read_motion(path, units="mm"), motion)


def test_a_trc_with_nan_for_gaps_and_frames_from_0(tmp_path, motion) -> None:
    _same(read_motion(write_trc(tmp_path / "t.trc", motion, gap="NaN", first=0)), motion)


def test_a_trc_whose_names_are_not_padded_reads_as_the_padded_one(tmp_path, motion) -> None:
    """Names each written once (``Frame# Time FH_L FH_C ...``, as a Kinect-to-OpenSim exporter
    writes them; C's review): the i-th name takes X<i>/Y<i>/Z<i>'s columns."""
    padded = read_motion(write_trc(tmp_path / "p.trc", motion))
    bare = read_motion(write_trc(tmp_path / "b.trc", motion, pad=False))
    assert bare.names == padded.names == motion.names and bare.fps == padded.fps
    np.testing.assert_array_equal(bare.points, padded.points)
    _same(bare, motion)


def test_a_trc_whose_axis_line_fits_no_name_layout_names_the_line(tmp_path, motion) -> None:
    path = write_trc(tmp_path / "b.trc", motion, pad=False)
    lines = path.read_text().split("\n")
    lines[4] = lines[4].replace("X2\tY2\tZ2", "Y2\tZ2\tX2")
    path.write_text("\n".join(lines))
    with pytest.raises(InputError, match=r"line 5: marker 'FH_C''s columns are \['Y2', 'Z2', 'X2'\], expected X2, Y2, Z2") as e:
        read_motion(path)
    assert "b.trc" in str(e.value) and "\n" not in str(e.value)
    padded = write_trc(tmp_path / "p.trc", motion)
    lines = padded.read_text().split("\n")
    lines[4] = lines[4].replace("X1\tY1\tZ1", "Y1\tZ1\tX1")
    padded.write_text("\n".join(lines))
    with pytest.raises(InputError, match=r"line 5: marker 'FH_L''s columns are \['Y1', 'Z1', 'X1'\], expected X, Y, Z"):
        read_motion(padded)


@pytest.mark.parametrize("frames", [39, 41])
def test_a_trc_whose_numframes_disagrees_with_its_rows_is_refused(tmp_path, motion, frames) -> None:
    """The documented choice: refused (as Qualisys NO_OF_FRAMES), so a copy cut at a line end is caught."""
    path = write_trc(tmp_path / "t.trc", motion, frames=frames)
    with pytest.raises(InputError, match=f"line 3: NumFrames is {frames} but the file holds 40 data rows") as e:
        read_motion(path)
    assert ("truncated" in str(e.value)) == (frames > 40) and "t.trc" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("name", list(WRITERS))
def test_a_truncated_row_and_a_non_numeric_cell_name_the_file_and_line(tmp_path, motion, name) -> None:
    path = WRITERS[name](tmp_path / name, motion)
    lines = path.read_text().splitlines()
    sep = "\t" if name.endswith(".trc") else ","
    row = next(i for i, line in enumerate(lines) if line.split(sep)[0] in ("105", "5", "4")
               and len(line.split(sep)) > 10)
    cut = lines[:row] + [lines[row][: len(lines[row]) // 2]] + lines[row + 1:]
    path.write_text("\n".join(cut) + "\n")
    with pytest.raises(InputError, match=f"line {row + 1} has .* fields, .*truncated") as e:
        read_motion(path)
    assert name in str(e.value) and "\n" not in str(e.value)
    cells = lines[row].split(sep)
    cells[5] = "12.3.4"
    path.write_text("\n".join(lines[:row] + [sep.join(cells)] + lines[row + 1:]) + "\n")
    with pytest.raises(InputError, match=f"line {row + 1}: field 6 is '12.3.4', not a number") as e:
        read_motion(path)
    assert name in str(e.value) and "\n" not in str(e.value)


def test_a_csv_of_no_known_layout_names_the_layouts_tried(tmp_path) -> None:
    path = tmp_path / "odd.csv"
    path.write_text("Sample,LBHD x,LBHD y,LBHD z\n1,2,3,4\n")
    with pytest.raises(InputError, match="odd.csv.*no marker layout nsa knows starts with 'Sample,LBHD x") as e:
        read_motion(path)
    msg = str(e.value)
    assert all(k in msg for k in ("nsa marker CSV", "Live Link Face", "Vicon Nexus", "OptiTrack Motive"))
    assert "\n" not in msg


def test_a_vicon_file_without_trajectories_says_so(tmp_path, motion) -> None:
    path = write_vicon(tmp_path / "v.csv", motion, devices=True)
    text = path.read_text()
    path.write_text(text[: text.index("Trajectories")])
    with pytest.raises(InputError, match=r"without a Trajectories section \(it has \['Devices'\]\)"):
        read_motion(path)


def test_the_real_animface_csvs_still_read_as_nsa_marker_csvs(shared_data) -> None:
    """Content detection leaves nsa's own layout (AnimFace's CSVs) to the reader it had."""
    m = read_motion(shared_data / "mocap" / "NoseMoCap.csv", default_units="cm")
    assert len(m.names) == 41 and m.fps == 60.0


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n_markers=st.integers(1, 12), n_frames=st.integers(2, 30), units=st.sampled_from(["mm", "cm", "m"]),
       gap=st.floats(0, 0.5), data=st.data())
def test_vicon_and_trc_round_trip_any_marker_count_gaps_and_units(tmp_path_factory, n_markers, n_frames, units,
                                                                   gap, data) -> None:
    seed = data.draw(st.integers(0, 2**31 - 1), label="seed")
    rng = np.random.default_rng(seed)
    pts = rng.normal(0, 500, (n_frames, n_markers, 3))
    pts[rng.random((n_frames, n_markers)) < gap] = np.nan
    m = Motion(tuple(f"M{i}" for i in range(n_markers)), pts, float(rng.choice([60, 100, 120, 250])))
    folder = tmp_path_factory.mktemp("hyp")
    for back in (read_motion(write_vicon(folder / "v.csv", m, units=units)),
                 read_motion(write_trc(folder / "t.trc", m, units=units))):
        _same(back, m, 0.0 if units == "mm" else 1e-9)


def test_banks_trained_from_the_three_exports_equal_the_c3d_trained_bank(small_corpus, tmp_path) -> None:
    """The same synthetic takes, markers read from their C3D and written as Vicon, Motive and TRC:
    every model and preprocessor array equal to the C3D-trained bank's (array-equal: the exports
    carry every float64 digit)."""
    from nsa.dataset import Dataset, write_manifest
    from nsa.hmm.bank import model_arrays
    from nsa.hmm.train import train_bank

    src = Dataset.load(small_corpus)
    takes = src.takes[:4]
    opts = dict(mode="action", n_states=3, seed=0, n_jobs=1, params={"n_restarts": 1, "n_iter": 5})
    ref = train_bank(src, records=takes, **opts)

    def arrays(bank) -> dict[str, np.ndarray]:
        out = {f"{n}.{k}": v for n in bank.names for k, v in model_arrays(bank.model(n)).items()}
        return out | {f"prep.{k}": np.asarray(v) for k, v in bank.preprocessor.to_arrays().items()}

    want = arrays(ref)
    for name, write in WRITERS.items():
        folder = tmp_path / name.replace(".", "_")
        folder.mkdir()
        rows = []
        for r in takes:
            shutil.copy(r.audio, folder / r.audio.name)
            motion = write(folder / f"{r.take_id}-{name}", read_motion(r.motion))
            rows.append(replace(r, audio=folder / r.audio.name, motion=motion))
        write_manifest(folder, rows)
        got = arrays(train_bank(Dataset.load(folder), **opts))
        assert got.keys() == want.keys()
        worst = max(float(np.max(np.abs(got[k].astype(float) - want[k].astype(float)), initial=0.0))
                    for k in want if want[k].dtype.kind in "fiub")
        print(f"[exports] {name}: {len(want)} arrays, largest difference from the C3D bank {worst:.1e}")
        assert all(np.array_equal(got[k], want[k]) for k in want), name


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(list(WRITERS)), edits=st.lists(
    st.tuples(st.floats(0, 1), st.integers(0, 40), st.binary(max_size=6)), min_size=1, max_size=4))
def test_a_damaged_export_is_read_or_refused_in_one_line_never_a_traceback(tmp_path_factory, name, edits) -> None:
    """Byte edits anywhere (a span cut, bytes put in): the result is a Motion or an InputError."""
    rng = np.random.default_rng(7)
    m = Motion(MARKER_NAMES[:4], rng.normal(0, 50, (12, 4, 3)), 100.0)
    path = WRITERS[name](tmp_path_factory.mktemp("dmg") / name, m)
    data = path.read_bytes()
    for where, cut, put in edits:
        k = int(where * len(data))
        data = data[:k] + put + data[k + cut:]
    path.write_bytes(data)
    try:
        back = read_motion(path)
    except InputError as e:
        assert "\n" not in str(e)
    else:
        assert back.points.ndim == 3 and back.points.shape[1:] == (len(back.names), 3)


#: Pre-registered (/tmp/nsa_coord/M_lab_exports.md, 06:47 UTC, before the run): an align = "none"
#: set exported Y up trains the Z-up set's arrays within float rounding through the one placing transform.
AXES_TOL = 1e-6


def test_an_align_none_set_exported_y_up_trains_as_the_z_up_one(small_corpus, tmp_path) -> None:
    """Head-space takes (no skull markers, mapping align = "none") written as Motive exports in its
    default Y up and as Vicon exports in Z up: nsa needs no axis conversion, the one rigid placement
    of the set onto the head frame absorbs the world frame."""
    from nsa.dataset import Dataset, write_manifest
    from nsa.hmm.bank import model_arrays
    from nsa.hmm.train import train_bank
    from nsa.prep.pipeline import Preprocessor

    face = tuple(n for n in MARKER_NAMES if n not in ("FH_L", "FH_C", "FH_R", "NB", "NT"))
    src = Dataset.load(small_corpus)
    records = src.takes[:4]
    raw = src.load_takes(records)
    prep = Preprocessor().fit(raw)
    keep = [MARKER_NAMES.index(n) for n in face]
    y_up = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # (x, y, z) -> (x, z, -y): a proper rotation
    banks = {}
    for name, write, R in (("vicon.csv", write_vicon, np.eye(3)), ("motive.csv", write_motive, y_up)):
        folder = tmp_path / name.replace(".", "_")
        folder.mkdir()
        (folder / "head.toml").write_text('name = "head"\npartial = true\nalign = "none"\n[markers]\n'
                                          + "".join(f'{n} = "{n}"\n' for n in face))
        rows = []
        for r, tk in zip(records, raw):
            pts = prep.align(tk.markers)[0][:, keep] @ R.T
            shutil.copy(r.audio, folder / r.audio.name)
            motion = write(folder / f"{r.take_id}-{name}", Motion(face, pts, tk.fps))
            rows.append(replace(r, audio=folder / r.audio.name, motion=motion, mapping="head.toml", fps=tk.fps))
        write_manifest(folder, rows)
        banks[name] = train_bank(Dataset.load(folder), mode="action", n_states=3, seed=0, n_jobs=1,
                                 params={"n_restarts": 1, "n_iter": 5})
    z, y = banks["vicon.csv"], banks["motive.csv"]
    assert z.preprocessor.align_ == y.preprocessor.align_ == "none"
    pairs = [(z.preprocessor.mean_face_, y.preprocessor.mean_face_)]
    pairs += [(a, model_arrays(y.model(n))[k]) for n in z.names for k, a in model_arrays(z.model(n)).items()
              if a.dtype.kind == "f"]
    worst = max(float(np.max(np.abs(a - b), initial=0.0)) for a, b in pairs)
    print(f"[exports] align none, Motive Y up vs Vicon Z up: largest difference of {len(pairs)} arrays {worst:.1e}")
    assert worst <= AXES_TOL
