"""Fuzzing every file loader: mutated valid files and random bytes (hypothesis), each case run in
a worker process that the bench watches, so a crash (segmentation fault in a C library), a hang
or a memory blow-up is counted instead of ending the run.

    python bench/bench_fuzz.py                 # 2000 cases per loader
    python bench/bench_fuzz.py --quick         # 200 cases per loader
    python bench/bench_fuzz.py --only c3d wav --cases 5000

A case passes when the loader returns or raises a documented error (``nsa.errors.NsaError`` and
the target's own, e.g. ``robot.errors.RobotError``): the CLI prints those as one line. Anything
else is a "traceback"; a worker that dies is a "crash"; a case over ``--timeout`` s is a "hang".
Crashing and hanging inputs are kept under out/bench/fuzz_cases/ to replay.

Adding a loader: one ``register(Target(...))`` (see ``Target``); tests/nsa/io/test_fuzz_*.py run
the same targets with fewer cases. The shape is described in /tmp/nsa_coord/fuzz_api.md.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import shutil
import signal
import sys
import tempfile
import time
import traceback
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report  # noqa: E402


# --- the registry --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    """One loader under fuzz.

    ``make(folder)`` writes a valid input into the empty ``folder`` and returns the path that
    ``load`` takes (a file, or a folder for multi-file inputs). ``mutate``: the files (relative to
    ``folder``) a case may damage, one per case; default: the returned file, or every file under
    the returned folder. ``errors``: documented exception types besides ``nsa.errors.NsaError``.
    ``area``: who owns the loader (a column of the table). ``codec = (encode, decode)`` fuzzes
    the content behind a file's integrity checks: ``encode(file)`` gives ``{"record": JSON-like,
    "arrays": {name: ndarray}}``, cases edit it (``content_strategy``), and ``decode(content,
    file)`` writes a file that passes the hashes; an edit that cannot be written raises
    ``Unbuildable`` and is not counted.
    """

    name: str
    make: Callable[[Path], Path]
    load: Callable[[Path], Any]
    errors: tuple[type[BaseException], ...] = ()
    mutate: tuple[str, ...] = ()
    area: str = "nsa"
    codec: tuple[Callable[[Path], bytes], Callable[[bytes, Path], None]] | None = None


TARGETS: dict[str, Target] = {}


def register(target: Target) -> Target:
    if target.name in TARGETS:
        raise ValueError(f"fuzz target {target.name!r} registered twice")
    TARGETS[target.name] = target
    return target


# --- seed inputs of the nsa loaders -------------------------------------------------------------
def _signal(seconds: float = 0.25, sr: int = 16000) -> np.ndarray:
    t = np.arange(int(seconds * sr)) / sr
    return (0.3 * np.sin(2 * np.pi * 220 * t) * np.hanning(t.size)).astype(np.float32)


def _audio_maker(ext: str) -> Callable[[Path], Path]:
    def make(folder: Path) -> Path:
        from nsa.io.audio import save_audio

        return save_audio(folder / f"clip{ext}", _signal(), 16000)
    return make


def _load_audio(path: Path) -> Any:
    from nsa.io.audio import load_audio

    return load_audio(path, sr=None)


def _motion(frames: int = 40) -> Any:
    from nsa.io.mocap import Motion
    from nsa.markers import MARKER_NAMES

    rng = np.random.default_rng(3)
    pts = rng.normal(scale=40.0, size=(frames, len(MARKER_NAMES), 3))
    pts[5:8, 3] = np.nan  # a short dropout, as captures have
    return Motion(MARKER_NAMES, pts, 60.0)


def _motion_maker(ext: str) -> Callable[[Path], Path]:
    def make(folder: Path) -> Path:
        from nsa.io.mocap import write_motion

        return write_motion(folder / f"take{ext}", _motion())
    return make


def _read_motion(path: Path) -> Any:
    from nsa.io.mocap import read_motion

    return read_motion(path)


def _make_tracks(folder: Path) -> Path:
    rng = np.random.default_rng(4)
    lines = ["# fps: 100", "time_s,jaw_open,lip_x,lip_y"]
    lines += [f"{i / 100:.2f}," + ",".join(f"{v:.4f}" for v in rng.normal(size=3)) for i in range(60)]
    path = folder / "tracks.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def _read_tracks(path: Path) -> Any:
    from nsa.io.mocap import read_tracks

    return read_tracks(path)


def _make_dataset(folder: Path) -> Path:
    import json

    from nsa.dataset import TakeRecord, write_manifest

    root = folder / "data"
    recs = [TakeRecord(f"P0{p}_{a}_01", f"P0{p}", "FM"[p % 2], a, 1, root / "audio" / f"P0{p}_{a}_01.wav",
                       root / "motion" / f"P0{p}_{a}_01.c3d", 60.0)
            for p in (1, 2) for a in ("laugh", "cry")]
    root.mkdir()
    write_manifest(root, recs)
    (root / "corpus.json").write_text(json.dumps({"generator": "nsa.corpus", "params": {"seed": 0}}))
    return root


def _load_dataset(path: Path) -> Any:
    from nsa.dataset import Dataset

    return Dataset.load(path)


def _tiny_model() -> tuple[Any, Any]:
    from nsa.hmm.avhmm import AVHMM

    rng = np.random.default_rng(5)
    V = [rng.normal(size=(30, 2)) for _ in range(2)]
    A = [rng.normal(size=(30, 13)) for _ in range(2)]
    return AVHMM(n_states=2, n_iter=3, n_restarts=1, random_state=0).fit(V, A), None


def _make_model(folder: Path) -> Path:
    from nsa.hmm.modelfile import save_model

    model, prep = _tiny_model()
    return save_model(folder / "model.npz", model, prep, {"name": "laugh", "action": "laugh"})


def _load_model(path: Path) -> Any:
    from nsa.hmm.modelfile import load_model

    return load_model(path)


def _make_bank(folder: Path) -> Path:
    from nsa.features import MfccConfig
    from nsa.hmm.bank import Bank, BankEntry

    model, prep = _tiny_model()
    bank = Bank([BankEntry("P01_laugh", model, "P01", "laugh", "F"),
                 BankEntry("P02_cry", model, "P02", "cry", "M")], prep, MfccConfig(), 48000, 60.0)
    return bank.save(folder / "bank.npz")


def _load_bank(path: Path) -> Any:
    from nsa.hmm.bank import Bank

    return Bank.load(path)


def _make_classifier(folder: Path) -> Path:
    from nsa.classify import ActionClassifier

    rng = np.random.default_rng(6)
    X = [rng.normal(loc=i % 2, size=(40, 13)) for i in range(8)]
    return ActionClassifier().fit(X, ["laugh", "cry"] * 4).save(folder / "detector.npz")


def _load_classifier(path: Path) -> Any:
    from nsa.classify import ActionClassifier

    return ActionClassifier.load(path)


def _make_retarget(folder: Path) -> Path:
    from nsa.retarget import Retarget

    rng = np.random.default_rng(7)
    base = rng.normal(scale=40.0, size=(30, 3))
    dirs = rng.normal(size=(3, 30, 3)) * (rng.random((3, 30, 1)) < 0.3)
    qs = rng.uniform(-0.5, 0.5, size=(80, 3))
    sites = base + np.einsum("nk,kmd->nmd", qs, dirs) * 10
    ret = Retarget(kernels=("thin_plate_spline",), smoothings=(0.0,), neighbors=(None,), seed=1).fit(
        ["a", "b", "c"], np.array([[-0.5, 0.5]] * 3), np.zeros(3), base, qs, sites)
    return ret.save(folder / "retarget.npz")


def _load_retarget(path: Path) -> Any:
    from nsa.retarget import Retarget

    return Retarget.load(path)


for _ext in (".wav", ".flac", ".ogg"):
    register(Target(_ext[1:], _audio_maker(_ext), _load_audio))
register(Target("c3d", _motion_maker(".c3d"), _read_motion))
register(Target("qualisys_tsv", _motion_maker(".tsv"), _read_motion))


def _cells(row: np.ndarray) -> list[str]:
    return ["" if v != v else repr(float(v)) for v in row.reshape(-1).tolist()]


def _make_vicon(folder: Path) -> Path:
    """A Vicon Nexus CSV: a Devices section, then Trajectories (Subject:Marker over X/Y/Z, roles, units)."""
    m = _motion()
    out = ["Devices", "1000", ",,Force Plate 1 - Force,", "Frame,Sub Frame,Fz", ",,N", "1,0,700", "",
           "Trajectories", f"{m.fps:g},,,", ",," + ",".join(f"Lab01:{n},," for n in m.names),
           "Frame,Sub Frame," + ",".join("X,Y,Z" for _ in m.names), ",," + ",".join(["mm"] * 3 * len(m.names))]
    out += [f"{101 + k},0," + ",".join(_cells(m.points[k])) for k in range(m.n_frames)]
    (folder / "vicon.csv").write_text("\n".join(out) + "\n")
    return folder / "vicon.csv"


def _make_motive(folder: Path) -> Path:
    """An OptiTrack Motive 1.23 CSV: key/value line, Type / Name / ID / component / axis rows, one
    rigid body beside the labelled markers."""
    m = _motion()
    cols = [("Marker", f"Face:{n}", "Position", a) for n in m.names for a in "XYZ"]
    cols += [("Rigid Body", "Head", "Rotation", a) for a in "XYZW"]
    out = [f"Format Version,1.23,Take Name,fuzz,Export Frame Rate,{m.fps:.6f},Total Exported Frames,{m.n_frames},"
           "Rotation Type,Quaternion,Length Units,Millimeters,Coordinate Space,Global", ""]
    out += [",".join(["", row] + [c[i] for c in cols]) for i, row in ((0, "Type"), (1, "Name"))]
    out += [",".join(["", "ID"] + [str(j // 3 + 1) for j in range(len(cols))]),
            ",".join(["", ""] + [c[2] for c in cols]), ",".join(["Frame", "Time (Seconds)"] + [c[3] for c in cols])]
    out += [f"{k},{k / m.fps:.6f}," + ",".join(_cells(m.points[k]) + ["0.5"] * 4) for k in range(m.n_frames)]
    (folder / "motive.csv").write_text("\n".join(out) + "\n")
    return folder / "motive.csv"


def _make_trc(folder: Path) -> Path:
    """A TRC as OpenSim writes it: tab-separated header keys and values, names over three cells."""
    m = _motion()
    out = ["PathFileType\t4\t(X/Y/Z)\ttake.trc",
           "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
           f"{m.fps:.2f}\t{m.fps:.2f}\t{m.n_frames}\t{len(m.names)}\tmm\t{m.fps:.2f}\t1\t{m.n_frames}",
           "Frame#\tTime\t" + "\t".join(f"{n}\t\t" for n in m.names),
           "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(len(m.names))), ""]
    out += [f"{1 + k}\t{k / m.fps:.6f}\t" + "\t".join(_cells(m.points[k])) for k in range(m.n_frames)]
    (folder / "take.trc").write_text("\n".join(out) + "\n")
    return folder / "take.trc"


register(Target("vicon_csv", _make_vicon, _read_motion))
register(Target("motive_csv", _make_motive, _read_motion))
register(Target("trc", _make_trc, _read_motion))
register(Target("marker_csv", _motion_maker(".csv"), _read_motion))
register(Target("tracks_csv", _make_tracks, _read_tracks))
register(Target("manifest", _make_dataset, _load_dataset, mutate=("data/manifest.csv", "data/corpus.json")))
class Unbuildable(Exception):
    """A content mutation that cannot be written as a file (not a case of the loader)."""


def _encode_arrayfile(path: Path) -> dict[str, Any]:
    """An arrayfile's content: the record (without its hashes) and the arrays."""
    import json

    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    record = json.loads(bytes(data.pop("__meta__")).decode())
    record.pop("digest", None)
    record.pop("arrays", None)
    return {"record": record, "arrays": data}


def _decode_arrayfile(doc: dict[str, Any], path: Path) -> None:
    """Write ``doc`` (a mutated ``_encode_arrayfile`` content) as an arrayfile whose hashes and
    digest are right, so the loader's own checks of the content are what is tested."""
    import json
    import zipfile

    from nsa.io.arrayfile import _digest, array_sha256

    record, arrays = dict(doc["record"]), doc["arrays"]
    record["arrays"] = {k: {"shape": list(a.shape), "dtype": a.dtype.str, "sha256": array_sha256(a)}
                        for k, a in arrays.items()}
    record["digest"] = _digest(record)
    meta = np.frombuffer(json.dumps(record, sort_keys=True).encode(), dtype=np.uint8)
    with zipfile.ZipFile(path, "w") as zf:  # np.savez's layout: one .npy member per array
        for k, a in {**arrays, "__meta__": meta}.items():
            with zf.open(f"{k}.npy", "w") as f:
                np.lib.format.write_array(f, a, allow_pickle=False)


def content_strategy() -> Any:
    """Cases for a codec target: 1-4 edits of the content, each (kind, position fraction, value):
    a record value replaced (by null, a bool, an extreme or negative number, NaN, text, an empty
    or short list, an empty object) or deleted; an array element set to an extreme value; an
    array replaced by one of another shape or dtype."""
    from hypothesis import strategies as st

    value = st.one_of(st.none(), st.booleans(), st.sampled_from([0, -1, 1, 2, 2**31, -(2**63), 2**64]),
                      st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6),
                      st.just([]), st.just({}), st.lists(st.integers(-3, 3), max_size=4))
    number = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -1.0, 1e308]))
    shape = st.lists(st.integers(0, 4), max_size=3).map(tuple)
    edit = st.one_of(
        st.tuples(st.just("set"), st.floats(0, 1), value),
        st.tuples(st.just("del"), st.floats(0, 1), st.none()),
        st.tuples(st.just("elem"), st.floats(0, 1), st.tuples(st.floats(0, 1), number)),
        st.tuples(st.just("array"), st.floats(0, 1), st.tuples(shape, st.sampled_from(["<f8", "<f4", "<i8", "|b1"]))),
    )
    return st.lists(edit, min_size=1, max_size=4).map(lambda edits: ("content", 0, edits))


def _leaves(obj: Any, path: tuple = ()) -> list[tuple]:
    """Paths of every value inside a JSON-like record."""
    out = [path] if path else []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _leaves(v, path + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _leaves(v, path + (i,))
    return out


def apply_content(doc: dict[str, Any], case: tuple) -> dict[str, Any]:
    import copy

    record, arrays = copy.deepcopy(doc["record"]), dict(doc["arrays"])
    for kind, frac, value in case[2]:
        if kind in ("set", "del"):
            paths = _leaves(record)
            if not paths:
                continue
            *parent_path, key = paths[min(int(frac * len(paths)), len(paths) - 1)]
            parent = record
            for k in parent_path:
                parent = parent[k]
            if kind == "set":
                parent[key] = value
            elif isinstance(parent, dict):
                del parent[key]
            else:
                parent.pop(key)
        elif arrays:
            names = sorted(arrays)
            name = names[min(int(frac * len(names)), len(names) - 1)]
            if kind == "elem":
                a = arrays[name].copy()
                if a.size:
                    where, v = value
                    try:
                        a.flat[min(int(where * a.size), a.size - 1)] = v
                    except (ValueError, OverflowError, TypeError):
                        raise Unbuildable(f"{v!r} in a {a.dtype} array") from None
                arrays[name] = a
            else:
                shp, dtype = value
                arrays[name] = np.resize(arrays[name].astype(dtype), shp)
    return {"record": record, "arrays": arrays}


ARRAYFILE = (_encode_arrayfile, _decode_arrayfile)
for _name, _make, _load in (("model", _make_model, _load_model), ("bank", _make_bank, _load_bank),
                            ("classifier", _make_classifier, _load_classifier),
                            ("retarget", _make_retarget, _load_retarget)):
    register(Target(_name, _make, _load))
    register(Target(f"{_name}_content", _make, _load, codec=ARRAYFILE))


# --- the robot loaders (engineer R): robot.simulated.fuzz's ``bytes -> None`` targets; their
# documented errors are robot.simulated.fuzz.DOCUMENTED (CommError, ServoFaultError, RigConfigError)
def _robot_target(name: str, fn: str, seed: Callable[[], bytes]) -> Target:
    def make(folder: Path) -> Path:
        path = folder / name
        path.write_bytes(seed())
        return path

    def load(path: Path) -> Any:
        from robot.simulated import fuzz as robot_fuzz

        return getattr(robot_fuzz, fn)(path.read_bytes())
    from robot.simulated.fuzz import DOCUMENTED

    return Target(name, make, load, errors=DOCUMENTED, area="robot")


def _robot_seed(fn: str) -> Callable[[], bytes]:
    def seed() -> bytes:
        from robot.simulated import fuzz as robot_fuzz

        return getattr(robot_fuzz, fn)()
    return seed


def _rig_bytes() -> bytes:
    from nsa.paths import DEFAULT_RIG

    return DEFAULT_RIG.read_bytes()


register(_robot_target("protocol2_status_packet", "status_packet", _robot_seed("valid_status")))
register(_robot_target("rig_toml", "rig_toml", _rig_bytes))
register(_robot_target("calibration_json", "calibration_json", _robot_seed("valid_calibration")))


# --- cases -----------------------------------------------------------------------------------------
# Values that parsers mishandle: length and count fields at their limits, text that is almost a
# number, separators, NUL, a byte-order mark.
TOKENS = (b"\x00", b"\xff", b"\x7f", b"\x80", b"\x00\x00", b"\xff\xff", b"\xff\xff\xff\x7f",
          b"\x00\x00\x80\x7f", b"\x00\x00\xc0\x7f", b"nan", b"-nan", b"inf", b"-1", b"0", b"1e308",
          b"1e-320", b"99999999999999999999", b"", b",", b"\t", b"\n", b"\r\n", b'"', b"#", b"=",
          b"[", b"]", b"{", b"}", b"\xef\xbb\xbf", b"\xc3(")


def case_strategy(n_files: int) -> Any:
    """A hypothesis strategy of cases: ``("bytes", file_index, data)`` (the file replaced by
    random bytes) or ``("mutate", file_index, ops)`` with ops (kind, position fraction, value)."""
    from hypothesis import strategies as st

    pos = st.one_of(st.floats(0, 1), st.floats(0, 0.05))  # headers are where the lengths live
    op = st.one_of(
        st.tuples(st.just("set"), pos, st.integers(0, 255)),
        st.tuples(st.just("flip"), pos, st.integers(0, 7)),
        st.tuples(st.just("token"), pos, st.sampled_from(TOKENS)),
        st.tuples(st.just("insert"), pos, st.binary(min_size=1, max_size=16)),
        st.tuples(st.just("delete"), pos, st.integers(1, 64)),
        st.tuples(st.just("truncate"), st.floats(0, 1), st.just(0)),
        st.tuples(st.just("repeat"), pos, st.integers(1, 256)),
    )
    index = st.integers(0, max(n_files - 1, 0))
    return st.one_of(
        st.tuples(st.just("mutate"), index, st.lists(op, min_size=1, max_size=6)),
        st.tuples(st.just("bytes"), index, st.binary(max_size=2048)),
    )


def apply_case(data: bytes, case: tuple) -> bytes:
    kind, _, payload = case
    if kind == "bytes":
        return bytes(payload)
    b = bytearray(data)
    for op, frac, value in payload:
        i = min(int(frac * len(b)), max(len(b) - 1, 0))
        if op == "set" and b:
            b[i] = value
        elif op == "flip" and b:
            b[i] ^= 1 << value
        elif op == "token":
            b[i:i + len(value)] = value
        elif op == "insert":
            b[i:i] = value
        elif op == "delete":
            del b[i:i + value]
        elif op == "truncate":
            del b[i:]
        elif op == "repeat":
            b[i:i] = b[i:i + value]
    return bytes(b)


# --- the worker -------------------------------------------------------------------------------------
@dataclass
class Result:
    target: str
    cases: int = 0
    loaded: int = 0
    errors: int = 0
    tracebacks: Counter = field(default_factory=Counter)
    examples: dict[str, str] = field(default_factory=dict)
    hangs: int = 0
    crashes: int = 0
    slowest_s: float = 0.0
    seconds: float = 0.0
    kept: list[str] = field(default_factory=list)

    def row(self) -> dict[str, Any]:
        return {"loader": self.target, "area": TARGETS[self.target].area, "cases": self.cases,
                "loaded": self.loaded, "documented_errors": self.errors,
                "tracebacks": sum(self.tracebacks.values()), "hangs": self.hangs, "crashes": self.crashes,
                "slowest_case_ms": round(1000 * self.slowest_s, 1),
                "cases_per_s": round(self.cases / self.seconds, 1) if self.seconds else 0.0}


def _mapped_bytes() -> int:
    """This process's mapped address space in bytes (what RLIMIT_AS counts); 0 where /proc is absent."""
    try:
        return int(Path("/proc/self/statm").read_text().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


class _Alarm(BaseException):
    """Raised by SIGALRM inside a case that runs too long (a BaseException: no loader catches it)."""


def _worker(name: str, seed_dir: str, case_dir: str, n: int, hyp_seed: int, timeout: float,
            memory_mb: int, conn: Any) -> None:
    """Run ``n`` hypothesis cases of ``name``; report each outcome on ``conn``."""
    from hypothesis import HealthCheck, Phase, given, seed, settings

    from nsa.errors import NsaError

    target = TARGETS[name]
    # a forked worker starts with its parent's address space, which late in a long test session
    # can already exceed memory_mb: the cap is what a case may map beyond that, not a total
    cap = _mapped_bytes() + (memory_mb << 20)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    signal.signal(signal.SIGALRM, lambda *_: (_ for _ in ()).throw(_Alarm()))
    root, work = Path(seed_dir), Path(case_dir)
    entry = Path((root / ".entry").read_text())
    files = _mutable_files(target, root, entry)
    encode, decode = target.codec or (lambda p: p.read_bytes(), lambda b, p: p.write_bytes(b))
    originals = [encode(root / f) for f in files]
    mutate = apply_content if target.codec else apply_case
    allowed = (NsaError, *target.errors)

    @settings(max_examples=n, database=None, deadline=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck), derandomize=False)
    @seed(hyp_seed)
    @given(case=content_strategy() if target.codec else case_strategy(len(files)))
    def run(case: tuple) -> None:
        shutil.rmtree(work, ignore_errors=True)
        shutil.copytree(root, work)
        i = case[1]
        try:
            decode(mutate(originals[i], case), work / files[i])
        except Unbuildable:
            return
        conn.send(("start", None))
        t0 = time.perf_counter()
        signal.setitimer(signal.ITIMER_REAL, timeout)
        try:
            target.load(work / entry)
            outcome = "loaded"
        except allowed:
            outcome = "error"
        except _Alarm:
            outcome = "hang"
        except Exception as e:  # noqa: BLE001 - what the fuzzer is looking for
            tb = traceback.extract_tb(e.__traceback__)[-1]
            outcome = f"traceback:{type(e).__name__} at {Path(tb.filename).name}:{tb.lineno}: {e}"[:300]
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
        dt = time.perf_counter() - t0
        snapshot = None
        if outcome not in ("loaded", "error"):  # this case's files, before the next case replaces them
            snapshot = work.parent / f"problem-{time.time_ns()}"
            shutil.copytree(work, snapshot)
        conn.send(("done", (outcome, dt, snapshot and str(snapshot))))

    try:
        run()
    finally:
        conn.send(("end", None))
        conn.close()


def _mutable_files(target: Target, root: Path, entry: Path) -> list[str]:
    if target.mutate:
        return list(target.mutate)
    p = root / entry
    if p.is_dir():
        return sorted(f.relative_to(root).as_posix() for f in p.rglob("*") if f.is_file())
    return [entry.as_posix()]


MAX_UNSTARTED = 3  # a worker that dies before any case is the harness's failure, not a case's


def fuzz(name: str, cases: int, *, seed: int = 0, timeout: float = 10.0, memory_mb: int = 3072,
         keep_dir: str | Path | None = None) -> Result:
    """Run ``cases`` cases of target ``name`` in worker processes; a worker that crashes or hangs
    is replaced (with the next hypothesis seed) until the count is reached. ``memory_mb``: what a
    case may map beyond the worker's start. ``MAX_UNSTARTED`` workers in a row that die before any
    case raise RuntimeError."""
    target = TARGETS[name]
    res = Result(name)
    ctx = mp.get_context("fork")
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix=f"nsa-fuzz-{name}-") as tmp:
        seed_dir, case_dir = Path(tmp) / "seed", Path(tmp) / "case"
        seed_dir.mkdir()
        entry = target.make(seed_dir).relative_to(seed_dir)
        (seed_dir / ".entry").write_text(str(entry))
        hyp_seed = seed
        unstarted = 0  # workers in a row that died before their first case: respawning them would loop
        while res.cases < cases:
            parent, child = ctx.Pipe(duplex=False)
            proc = ctx.Process(target=_worker, args=(name, str(seed_dir), str(case_dir), cases - res.cases,
                                                     hyp_seed, timeout, memory_mb, child), daemon=True)
            proc.start()
            child.close()
            hyp_seed += 1
            started = None
            while True:
                if not parent.poll(timeout * 2 + 30 if started else 300):
                    if started is None:
                        proc.kill()
                        raise RuntimeError(f"fuzz worker for {name} did not start")
                    proc.kill()  # a hang the in-process alarm could not break (in C code)
                    res.hangs += 1
                    res.cases += 1
                    _keep(case_dir, keep_dir, name, "hang", res)
                    break
                try:
                    kind, payload = parent.recv()
                except EOFError:  # the worker died
                    if started is not None:
                        res.crashes += 1
                        res.cases += 1
                        _keep(case_dir, keep_dir, name, f"crash{proc.exitcode}", res)
                    else:
                        proc.join(5)
                        unstarted += 1
                        if unstarted >= MAX_UNSTARTED:
                            raise RuntimeError(f"fuzz workers for {name} died {unstarted} times in a row before "
                                               f"their first case (last exit code {proc.exitcode})")
                    break
                if kind == "start":
                    started = time.perf_counter()
                    unstarted = 0
                elif kind == "done":
                    outcome, dt, snapshot = payload
                    started = None
                    res.cases += 1
                    res.slowest_s = max(res.slowest_s, dt)
                    if outcome == "loaded":
                        res.loaded += 1
                    elif outcome == "error":
                        res.errors += 1
                    elif outcome == "hang":
                        res.hangs += 1
                        _keep(Path(snapshot), keep_dir, name, "hang", res)
                    else:
                        key = outcome.split(":", 2)[1].split(" at ")[0]
                        res.tracebacks[key] += 1
                        res.examples.setdefault(key, outcome)
                        _keep(Path(snapshot), keep_dir, name, "traceback", res)
                elif kind == "end":
                    break
            proc.join(5)
            if proc.is_alive():
                proc.kill()
            parent.close()
    res.seconds = time.perf_counter() - t_start
    return res


def _keep(case_dir: Path, keep_dir: str | Path | None, name: str, what: str, res: Result) -> None:
    if keep_dir is None or len(res.kept) >= 20 or not case_dir.exists():
        return
    dst = Path(keep_dir) / f"{name}-{what}-{len(res.kept)}"
    shutil.rmtree(dst, ignore_errors=True)
    shutil.copytree(case_dir, dst)
    res.kept.append(str(dst))


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="200 cases per loader")
    ap.add_argument("--cases", type=int, help="cases per loader (default 2000; 200 with --quick)")
    ap.add_argument("--only", nargs="+", metavar="NAME", help=f"loaders: {' '.join(TARGETS)}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds before a case is a hang")
    args = ap.parse_args(argv)
    n = args.cases or (200 if args.quick else 2000)
    names = args.only or list(TARGETS)
    unknown = [x for x in names if x not in TARGETS]
    if unknown:
        raise SystemExit(f"bench_fuzz: no loader {', '.join(unknown)}; there are {' '.join(TARGETS)}")
    results = []
    for name in names:
        r = fuzz(name, n, seed=args.seed, timeout=args.timeout, keep_dir="out/bench/fuzz_cases")
        print(f"  {name}: {r.row()}", flush=True)
        results.append(r)
    extra = {"cases_per_loader": n, "seed": args.seed, "timeout_s": args.timeout,
             "tracebacks": {r.target: dict(r.tracebacks) for r in results if r.tracebacks},
             "traceback_examples": {r.target: r.examples for r in results if r.examples},
             "kept_cases": {r.target: r.kept for r in results if r.kept},
             "load": os.getloadavg()}
    return report("fuzz", [r.row() for r in results], extra)


if __name__ == "__main__":
    main()
