"""A lab's own capture: a reduced marker set trains, synthesises and scores on its markers, and an
audio-motion offset (``offset_s``) syncs takes whose recorders started at different instants.

One small corpus (2 performers x 2 actions x 2 takes, the pristine voice) serves every test; T1 is
the paper's: the models of each performer x action trained on one take, scored on the other."""

from __future__ import annotations

import csv
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.dataset import Dataset, apply_offset, load_take
from nsa.errors import InputError, ModelFileError
from nsa.markers import MARKER_NAMES

# 18 of the 30, as a lab with a sparser face set might place them; 4 skull markers (no nose tip)
KEPT = ("FH_L", "FH_C", "FH_R", "NB", "BR_MID_L", "BR_MID_R", "LID_UP_L", "LID_UP_R", "CHK_L", "CHK_R",
        "NL_L", "UL_C", "LL_C", "MC_L", "MC_R", "CHIN", "JAW_L", "JAW_R")
#: The pre-registered bound (/tmp/nsa_coord/M_markers_offset.md, before any run): the reduced
#: set's T1 error on its markers within this factor of the full set's error on the same markers.
SUBSET_FACTOR = 1.5
SHIFT_S = 0.25  # 15 frames at 60 fps: the motion starts this long after the audio


@pytest.fixture(scope="module")
def corpus(tmp_path_factory) -> Path:
    from nsa.corpus import make_corpus

    print("[seed] own-capture corpus: seed=7, 2 performers x (laugh, sneeze) x 2 takes, channel none")
    return make_corpus(tmp_path_factory.mktemp("own") / "corpus", performers=2, takes=2, seed=7,
                       actions=("laugh", "sneeze"), channel="none")


def _mapping(folder: Path, names: tuple[str, ...]) -> Path:
    path = folder / "lab.toml"
    path.write_text('name = "lab"\npartial = true\n[markers]\n' + "".join(f'{n} = "{n}"\n' for n in names))
    return path


def _t1(raw, kept: tuple[str, ...] = KEPT) -> tuple[float, float, float]:
    """T1 mean RMS (mm) of avhmm on the ``kept`` markers, of the mean face on them, and on all of
    the takes' own markers."""
    from nsa.hmm.synth import PAPER, Synthesizer
    from nsa.hmm.takes import features_config, prepare_takes
    from nsa.hmm.train import fit_models, fit_preprocessor, hmm_params
    from nsa.research.baselines import MeanFace
    from nsa.research.evaluate import half_split, rms_mm

    train_ids = {t.take_id for t in half_split(raw, {t.take_id: t.record.take for t in raw})[0]}
    prep = fit_preprocessor([t for t in raw if t.take_id in train_ids])
    prepared = prepare_takes(raw, prep, features_config())
    train = [t for t in prepared if t.take_id in train_ids]
    test = [t for t in prepared if t.take_id not in train_ids]
    entries = fit_models(train, "person-action", hmm_params({"n_states": 4, "random_state": 0, "n_restarts": 1,
                                                             "n_iter": 10}))
    models = {(e.person, e.action): e.model for e in entries}
    keep = [prep.markers_.index(n) for n in kept]
    hmm, mean, own = [], [], []
    for tk in test:
        X = Synthesizer(models[tk.performer, tk.action], prep, PAPER).synthesize(tk.A)
        hmm.append(rms_mm(X[:, keep], tk.X[:, keep]))
        own.append(rms_mm(X, tk.X))
        group = [t for t in train if (t.performer, t.action) == (tk.performer, tk.action)]
        face = prep.inverse(MeanFace().fit([t.V for t in group], [t.A for t in group]).predict(tk.A))
        mean.append(rms_mm(face[:, keep], tk.X[:, keep]))
    return float(np.mean(hmm)), float(np.mean(mean)), float(np.mean(own))


def _with_mapping(ds: Dataset, names: tuple[str, ...]) -> Dataset:
    m = _mapping(ds.folder, names)
    return Dataset(ds.folder, [replace(r, mapping=str(m)) for r in ds.takes])


# -- a reduced marker set --------------------------------------------------------------------------
def test_a_reduced_marker_set_trains_close_to_the_full_set_and_beats_the_mean_face(corpus) -> None:
    ds = Dataset.load(corpus)
    full, _, _ = _t1(ds.load_takes())
    sub, mean_face, _ = _t1(_with_mapping(ds, KEPT).load_takes())
    print(f"[T1 on {len(KEPT)} kept markers] full-set model {full:.3f} mm, {len(KEPT)}-marker model {sub:.3f} mm "
          f"(x{sub / full:.3f}), mean face {mean_face:.3f} mm")
    assert sub <= SUBSET_FACTOR * full
    assert sub < mean_face


def test_the_bank_records_its_markers_synthesises_them_and_refuses_other_ones(corpus, tmp_path) -> None:
    from nsa.hmm.bank import Bank
    from nsa.hmm.takes import features_config, prepare_takes
    from nsa.hmm.train import train_bank

    ds = _with_mapping(Dataset.load(corpus), KEPT)
    bank = train_bank(ds, "person-action", 3, 0, n_jobs=1, params={"n_restarts": 1, "n_iter": 5})
    bank.save(tmp_path / "b")
    loaded = Bank.load(tmp_path / "b")
    assert loaded.preprocessor.markers_ == KEPT
    assert loaded.preprocessor.rigid_ == ("FH_L", "FH_C", "FH_R", "NB")
    tk = ds.load_take(ds.takes[0])
    X, _, _ = loaded.synthesize(prepare_takes([tk], loaded.preprocessor, features_config())[0].A)
    assert X.shape[1:] == (len(KEPT), 3) and np.isfinite(X).all()
    # the canonical 30 against a model of 18: refused, naming what differs
    full = Dataset.load(corpus).load_take(ds.takes[0].take_id)
    with pytest.raises(InputError, match=r"lacks \[\].*extra \['NT'"):
        prepare_takes([full], loaded.preprocessor, features_config())


def test_synth_writes_the_models_markers(corpus, tmp_path) -> None:
    from nsa.app.synthesize import synthesize_file
    from nsa.hmm.train import train_bank
    from nsa.io.mocap import read_motion

    ds = _with_mapping(Dataset.load(corpus), KEPT)
    bank = train_bank(ds, "action", 3, 0, n_jobs=1, params={"n_restarts": 1, "n_iter": 5})
    bank.save(tmp_path / "b")
    for suffix in (".c3d", ".csv"):
        out = tmp_path / f"m{suffix}"
        synthesize_file(str(tmp_path / "b"), str(ds.takes[0].audio), out, whole_clip=True, profile=None)
        assert read_motion(out).names == KEPT, suffix


def _lab_copy(corpus: Path, dst: Path) -> Path:
    """The corpus as a lab's data set folder: its manifest names a mapping of the ``KEPT`` markers."""
    shutil.copytree(corpus, dst)
    _mapping(dst, KEPT)
    rows = list(csv.DictReader(open(dst / "manifest.csv")))
    with open(dst / "manifest.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows([{**r, "mapping": "lab.toml"} for r in rows])
    return dst


@pytest.mark.slow  # the quick protocol end to end (~20 s on a loaded 2-core machine)
def test_nsa_eval_scores_a_reduced_set_on_its_markers(corpus, tmp_path) -> None:
    import json

    from nsa.cli import main

    _lab_copy(corpus, tmp_path / "lab")
    assert main(["eval", str(tmp_path / "lab"), "--protocol", "quick", "--jobs", "1",
                 "--json", str(tmp_path / "e.json")]) == 0
    s = json.loads((tmp_path / "e.json").read_text())["summary"]
    assert all(np.isfinite(s[m]["T1_mean_rms_mm"]) for m in s)
    assert s["avhmm"]["T1_mean_rms_mm"] < s["mean_face"]["T1_mean_rms_mm"]


def test_corpus_show_plots_a_reduced_set(corpus, tmp_path) -> None:
    """It indexed the 30 canonical positions into the take's 18 markers (an IndexError)."""
    from nsa.research.plots import corpus_show

    lab = _lab_copy(corpus, tmp_path / "lab")
    take = Dataset.load(lab).takes[0].take_id
    out = corpus_show(lab / take, tmp_path / "show.png")
    assert out["frames"] > 0 and (tmp_path / "show.png").stat().st_size > 10_000


def test_alignment_needs_three_skull_markers_not_on_one_line(corpus) -> None:
    from nsa.prep.pipeline import Preprocessor, skull_markers

    ds = Dataset.load(corpus)
    two = tuple(n for n in KEPT if n not in ("FH_L", "FH_R"))  # FH_C and NB left
    takes = _with_mapping(ds, two).load_takes()
    with pytest.raises(InputError, match="at least 3 skull markers.*the takes have FH_C, NB"):
        Preprocessor().fit(takes)
    with pytest.raises(InputError, match="lie on one line"):
        skull_markers(("FH_L", "FH_C", "FH_R"), skull=np.array([[0.0, 0, 0], [1, 1, 1], [2, 2, 2]]))
    assert skull_markers(KEPT) == ("FH_L", "FH_C", "FH_R", "NB")


def test_takes_with_other_markers_than_the_first_are_refused_by_name(corpus, tmp_path) -> None:
    ds = Dataset.load(corpus)
    m = _mapping(corpus, KEPT)
    mixed = Dataset(ds.folder, [replace(r, mapping=str(m)) if i != 2 else r for i, r in enumerate(ds.takes)])
    with pytest.raises(InputError, match=f"take {ds.takes[2].take_id} has other markers than the first take "
                                         f"{ds.takes[0].take_id} .*extra \\['NT'"):
        mixed.load_takes()


def test_a_stored_preprocessor_with_unknown_markers_is_refused(corpus) -> None:
    from nsa.prep.pipeline import Preprocessor

    prep = Preprocessor().fit(_with_mapping(Dataset.load(corpus), KEPT).load_takes())
    arrays = prep.to_arrays()
    assert Preprocessor.from_arrays(arrays).markers_ == KEPT
    with pytest.raises(ModelFileError, match="not canonical markers"):
        Preprocessor.from_arrays({**arrays, "prep_markers": np.array(("CHIN",) + KEPT[:-1])})


def test_the_canonical_30_store_as_before(small_prep) -> None:
    """The full set's preprocessor arrays keep their names and values (the model files of every
    bank trained so far load, and a retrain writes the same arrays)."""
    a = small_prep.to_arrays()
    assert tuple(a["prep_markers"]) == MARKER_NAMES
    assert tuple(a["prep_rigid"]) == ("FH_L", "FH_C", "FH_R", "NB", "NT")
    assert a["prep_pca_components"].shape[1] == 90


# -- the audio-motion offset -----------------------------------------------------------------------
def _shifted(corpus: Path, dst: Path, offset: float | None) -> Dataset:
    """The corpus with every take's audio delayed by ``SHIFT_S`` inside a file of the same length
    (so the motion starts ``SHIFT_S`` after the audio), and the manifest's offset_s = ``offset``."""
    import soundfile as sf

    src = Dataset.load(corpus)
    dst.mkdir()
    rows = []
    for r in src.takes:
        x, sr = sf.read(r.audio, dtype="float32")
        d = int(round(SHIFT_S * sr))
        sf.write(dst / f"{r.take_id}.wav", np.concatenate([np.zeros(d, np.float32), x[:-d]]), sr, subtype="FLOAT")
        shutil.copy(r.motion, dst / f"{r.take_id}.c3d")
        rows.append([r.take_id, r.performer, r.sex, r.action, r.take, f"{r.take_id}.wav", f"{r.take_id}.c3d",
                     "" if offset is None else f"{offset:g}"])
    with open(dst / "manifest.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["take_id", "performer", "sex", "action", "take", "audio", "motion", "offset_s"])
        w.writerows(rows)
    return Dataset.load(dst)


def _jaw_energy_lag(takes) -> int:
    """The lag (frames; > 0: the jaw follows the sound) at which the jaw's opening and the audio's
    frame energy correlate best, pooled over ``takes``."""
    lags = np.arange(-30, 31)
    total = np.zeros(len(lags))
    for tk in takes:
        jaw = tk.markers[:, MARKER_NAMES.index("NB"), 1] - tk.markers[:, MARKER_NAMES.index("CHIN"), 1]
        hop = tk.audio.size // tk.n_frames
        e = np.sqrt((tk.audio[: hop * tk.n_frames].reshape(tk.n_frames, hop) ** 2).mean(1))
        jaw, e = (jaw - jaw.mean()) / jaw.std(), (e - e.mean()) / e.std()
        total += [np.dot(jaw[max(0, k):len(jaw) + min(0, k)], e[max(0, -k):len(e) - max(0, k)]) / len(jaw)
                  for k in lags]
    return int(lags[np.argmax(total)])


def test_the_offset_lines_the_arrays_up_to_the_sample(corpus, tmp_path) -> None:
    original = Dataset.load(corpus).load_takes()
    synced = _shifted(corpus, tmp_path / "right", SHIFT_S).load_takes()
    unsynced = _shifted(corpus, tmp_path / "zero", None).load_takes()
    for a, b in zip(original, synced):
        n = b.n_frames
        assert n == a.n_frames - round(SHIFT_S * a.fps)
        np.testing.assert_array_equal(b.markers, a.markers[:n])
        np.testing.assert_allclose(b.audio, a.audio[: b.audio.size], atol=1e-7)
    own, right, zero = (_jaw_energy_lag(t) for t in (original, synced, unsynced))
    print(f"[offset] jaw-energy lag: corpus {own}, offset_s {SHIFT_S} -> {right}, offset_s 0 -> {zero} frames")
    assert right == own
    # without the offset the sound comes 15 frames late: the (broad) peak moves towards negative lags
    assert zero < own


def test_a_negative_offset_drops_the_motion_recorded_before_the_audio(corpus, tmp_path) -> None:
    """Mocap started first: 15 frames of motion before the audio, then the take; the recorders
    stopped together. offset_s = -0.25 gives back the original take exactly."""
    from nsa.io.mocap import read_motion, write_motion

    src = Dataset.load(corpus)
    dst = tmp_path / "neg"
    dst.mkdir()
    lead = round(SHIFT_S * 60)
    rows = ["take_id,performer,action,take,audio,motion,offset_s"]
    for r in src.takes[:2]:
        m = read_motion(r.motion)
        write_motion(dst / f"{r.take_id}.c3d", replace(m, points=np.concatenate([np.repeat(m.points[:1], lead, 0),
                                                                                 m.points])))
        shutil.copy(r.audio, dst / f"{r.take_id}.wav")
        rows.append(f"{r.take_id},{r.performer},{r.action},{r.take},{r.take_id}.wav,{r.take_id}.c3d,{-SHIFT_S:g}")
    (dst / "manifest.csv").write_text("\n".join(rows) + "\n")
    for a, b in zip(src.load_takes(src.takes[:2]), Dataset.load(dst).load_takes()):
        assert b.n_frames == a.n_frames
        np.testing.assert_allclose(b.markers, a.markers, atol=1e-3)  # C3D stores float32
        np.testing.assert_array_equal(b.audio, a.audio)
    # without the offset the 0.25 s more motion is an error naming both lengths
    with pytest.raises(InputError, match="differ by more than 0.1 s"):
        load_take(replace(Dataset.load(dst).takes[0], offset_s=0.0))


def test_the_right_offset_trains_to_a_lower_error(corpus, tmp_path) -> None:
    right = _t1(_shifted(corpus, tmp_path / "right", SHIFT_S).load_takes())[2]
    zero = _t1(_shifted(corpus, tmp_path / "zero", None).load_takes())[2]
    print(f"[offset T1] offset_s {SHIFT_S}: {right:.3f} mm, offset_s 0: {zero:.3f} mm")
    assert right < zero


@settings(max_examples=200, deadline=None)
@given(offset=st.floats(-1.9, 1.9, allow_nan=False), sr=st.sampled_from([8000, 16000, 44100, 48000]),
       fps=st.sampled_from([30.0, 50.0, 59.94, 60.0, 100.0, 120.0]))
def test_apply_offset_starts_both_streams_at_one_instant(offset, sr, fps) -> None:
    audio_t = np.arange(2 * sr) / sr                 # each sample holds its own time on the audio clock
    motion_t = np.arange(int(2 * fps)) / fps + offset  # each frame its time on the audio clock
    a, m = apply_offset(audio_t, sr, motion_t, fps, offset)
    assert abs(a[0] - m[0]) <= 0.5 / sr + 1e-12      # the first kept sample and frame: one instant
    assert a[-1] == audio_t[-1] and m[-1] == motion_t[-1]  # only the start is cut
    assert len(motion_t) - len(m) <= np.ceil(max(-offset, 0) * fps - 1e-9)


def test_offsets_round_trip_through_the_manifest(corpus, tmp_path) -> None:
    from nsa.dataset import write_manifest

    ds = _shifted(corpus, tmp_path / "d", -0.0125)
    assert {r.offset_s for r in ds.takes} == {-0.0125}
    write_manifest(ds.folder, [replace(r, offset_s=0.1 * i) for i, r in enumerate(ds.takes)])
    assert [r.offset_s for r in Dataset.load(ds.folder).takes] == [0.1 * i for i in range(len(ds.takes))]
    write_manifest(ds.folder, [replace(r, offset_s=0.0) for r in ds.takes])  # none: no column (corpus manifests as before)
    assert "offset_s" not in (ds.folder / "manifest.csv").read_text().splitlines()[0]


def test_bad_offsets_are_one_line_errors_naming_the_row(corpus, tmp_path) -> None:
    ds = _shifted(corpus, tmp_path / "d", SHIFT_S)
    text = (ds.folder / "manifest.csv").read_text()
    first = ds.takes[0].take_id
    for bad, match in (("soon", f"line 2 \\({first}\\): offset_s must be a number"),
                       ("nan", "offset_s must be a number")):
        (ds.folder / "manifest.csv").write_text(text.replace(f",{SHIFT_S:g}\n", f",{bad}\n", 1))
        with pytest.raises(InputError, match=match) as e:
            Dataset.load(ds.folder)
        assert "\n" not in str(e.value) and "offset_s" in str(e.value)
    for bad in (9.0, -9.0):
        with pytest.raises(InputError, match=f"take {first}: offset_s: {bad:g} s") as e:
            load_take(replace(ds.takes[0], offset_s=bad))
        assert "\n" not in str(e.value)


# -- a real capture: AnimFace's 41 markers, some canonical ones left unmapped ----------------------
def test_the_real_animface_capture_with_a_partial_mapping_imports_and_aligns(shared_data, tmp_path) -> None:
    """A lab mapping only part of its layout (no nose tip, no lids, no inner brows, two lip markers
    per lip less): the takes load on the mapped markers and align as the full set does there."""
    import tomllib

    from nsa.io.audio import save_audio
    from nsa.markers import indices
    from nsa.prep.align import head_motion_spread, umeyama
    from nsa.prep.pipeline import Preprocessor

    full = tomllib.loads((Path(__file__).parents[2] / "config" / "mappings" / "animface41.toml").read_text())
    (tmp_path / "lab.toml").write_text('name = "lab"\nunits = "cm"\npartial = true\n[markers]\n'
                                       + "".join(f'{n} = "{full["markers"][n]}"\n' for n in KEPT))
    rows = ["performer,action,audio,motion,mapping"]
    for name in ("JawMoCap", "CheeksMoCap"):
        n = sum(1 for _ in open(shared_data / "mocap" / f"{name}.csv")) - 1
        save_audio(tmp_path / f"{name}.wav", np.zeros(int(n / 60 * 16000), np.float32), 16000)  # no audio in AnimFace
        rows.append(f"AF,laugh,{name}.wav,{shared_data / 'mocap' / name}.csv,lab.toml")
    (tmp_path / "manifest.csv").write_text("\n".join(rows) + "\n")
    takes = Dataset.load(tmp_path).load_takes(sr=16000)
    assert all(t.marker_names == KEPT and np.isfinite(t.markers).all() for t in takes)
    prep = Preprocessor().fit(takes)
    full_takes = Dataset(tmp_path, [replace(r, mapping="animface41") for r in Dataset.load(tmp_path)]
                         ).load_takes(sr=16000)
    ref = Preprocessor().fit(full_takes)
    assert prep.rigid_ == ("FH_L", "FH_C", "FH_R", "NB")
    keep = indices(KEPT)
    for tk, whole in zip(takes, full_takes):
        aligned, sim = prep.align(tk.markers)
        skull = [KEPT.index(n) for n in prep.rigid_]
        before, after = head_motion_spread(tk.markers, skull), head_motion_spread(aligned, skull)
        full_aligned = ref.align(whole.markers)[0][:, keep]
        # Frame by frame the same face: the two head frames differ by one rigid transform (the
        # reference skull is placed on the canonical face by 4 markers here, 5 there); after it,
        # what is left is how differently the two fits removed each frame's head pose.
        s, R, t = umeyama(aligned.mean(0), full_aligned.mean(0), with_scale=False)
        gap = float(np.sqrt((((aligned @ R.T + t) - full_aligned) ** 2).sum(-1).mean()))
        print(f"{tk.take_id}: skull spread {before:.2f} -> {after:.2f} mm, median residual "
              f"{np.median(sim.residual_mm):.2f} mm, motion vs the 30-marker alignment {gap:.2f} mm")
        # the full set's own bound (tests/nsa/test_real_data.py); the gap is reported, not bounded
        # (AnimFace's nose tip, which the 30-marker fit also uses, moves in the cheek exercises)
        assert after < before and np.median(sim.residual_mm) < 2.0


def test_replay_and_its_files_use_the_models_markers(corpus, tmp_path) -> None:
    """A reduced set's bank through replay with a retarget fitted on the same markers: it plays to
    the end and its marker C3D holds the set's markers (the rig's default retarget is refused by
    name: tests/sim/test_retarget_subset.py)."""
    from nsa.cli import build_gate
    from nsa.hmm.train import train_bank
    from nsa.io.mocap import read_c3d
    from nsa.live.replay import replay
    from sim.rig import FaceRig, fit_retarget

    ds = _with_mapping(Dataset.load(corpus), KEPT)
    bank = train_bank(ds, "action", 3, 0, n_jobs=1, params={"n_restarts": 1, "n_iter": 5})
    rig = FaceRig.from_xml_path()
    ret = fit_retarget(rig, n_samples=200, seed=0, markers=KEPT, kernels=("thin_plate_spline",), smoothings=(0.0,),
                       neighbors=(None,), variances=(0.9999,))
    gate, clock = build_gate("mock", rig.config)
    s = replay(ds.takes[0].audio, bank, ret.with_source(bank.preprocessor.mean_face_), gate, tmp_path / "out",
               paced=False, frame_clock=clock)
    assert s["stop_reason"] == "end of clip" and s["frames_played"] == s["frames"] > 0
    assert read_c3d(tmp_path / "out" / "markers.c3d").names == KEPT


# -- align = "none": takes already in head space ---------------------------------------------------
FACE_ONLY = tuple(n for n in MARKER_NAMES if n not in ("FH_L", "FH_C", "FH_R", "NB", "NT"))  # no skull marker
#: Pre-registered bounds (/tmp/nsa_coord/M_capture_align_c3daudio.md, 05:55 UTC, before any run):
#: without alignment a take rotated per frame trains to at least this factor of the aligned error ...
UNALIGNED_FACTOR = 2.0
#: ... and the same takes stabilised, with align = "none", within this fraction of the aligned error.
STABILISED_TOL = 0.10


def _head_mapping(folder: Path, names: tuple[str, ...], align: str = '"none"') -> Path:
    path = folder / "head.toml"
    path.write_text(f'name = "head"\npartial = true\nalign = {align}\n[markers]\n'
                    + "".join(f'{n} = "{n}"\n' for n in names))
    return path


def _stabilised(raw) -> list:
    """Each take as a head-stabilised export holds it: every frame in the head frame (the skull fit
    of a preprocessor fitted on all takes, as a solver would remove the head pose)."""
    from nsa.prep.pipeline import Preprocessor

    prep = Preprocessor().fit(raw)
    return [replace(tk, markers=prep.align(tk.markers)[0]) for tk in raw]


def _rotated(takes, seed: int) -> list:
    """Smooth head motion put back on head-space takes: per frame a rotation of up to 15 degrees
    about each axis and a translation of up to 10 mm (sines of 0.4-1.2 Hz, random phases)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    out = []
    for tk in takes:
        t = np.arange(tk.n_frames)[:, None] / tk.fps
        f, ph = rng.uniform(0.4, 1.2, (2, 3)), rng.uniform(0, 2 * np.pi, (2, 3))
        R = Rotation.from_euler("xyz", 15 * np.sin(2 * np.pi * f[0] * t + ph[0]), degrees=True).as_matrix()
        shift = 10 * np.sin(2 * np.pi * f[1] * t + ph[1])
        out.append(replace(tk, markers=np.einsum("tij,tmj->tmi", R, tk.markers) + shift[:, None]))
    return out


def test_alignment_matters_for_a_take_rotated_per_frame(corpus) -> None:
    print("[seed] head motion: seed=11")
    moving = _rotated(_stabilised(Dataset.load(corpus).load_takes()), seed=11)
    aligned = _t1(moving, FACE_ONLY)[0]
    unaligned = _t1([replace(tk, align="none") for tk in moving], FACE_ONLY)[0]
    print(f"[align] T1 on the {len(FACE_ONLY)} face markers of takes rotated per frame: skull-aligned "
          f"{aligned:.3f} mm, align = none {unaligned:.3f} mm (x{unaligned / aligned:.2f})")
    assert unaligned >= UNALIGNED_FACTOR * aligned


def test_a_stabilised_export_without_skull_markers_trains_as_the_aligned_capture(corpus, tmp_path) -> None:
    """The corpus as a head-mounted rig or a solver exports it: head space, no skull markers, a
    mapping saying align = "none". Through files, manifest and mapping, it trains to the aligned
    capture's error on the same markers, and the model says alignment was skipped."""
    from nsa.hmm.bank import Bank
    from nsa.hmm.train import train_bank
    from nsa.io.mocap import Motion, write_c3d
    from nsa.markers import indices

    ds = Dataset.load(corpus)
    raw = ds.load_takes()
    folder = tmp_path / "hmc"
    folder.mkdir()
    _head_mapping(folder, FACE_ONLY)
    rows = ["take_id,performer,sex,action,take,audio,motion,mapping"]
    for r, tk in zip(ds.takes, _stabilised(raw)):
        write_c3d(folder / f"{r.take_id}.c3d", Motion(FACE_ONLY, tk.markers[:, indices(FACE_ONLY)], tk.fps))
        rows.append(f"{r.take_id},{r.performer},{r.sex},{r.action},{r.take},{r.audio},{r.take_id}.c3d,head.toml")
    (folder / "manifest.csv").write_text("\n".join(rows) + "\n")
    hmc = Dataset.load(folder)
    takes = hmc.load_takes()
    assert {(t.align, t.marker_names) for t in takes} == {("none", FACE_ONLY)}
    aligned, mean_face, _ = _t1(raw, FACE_ONLY)
    head_space = _t1(takes, FACE_ONLY)[0]
    print(f"[align none] T1 on the {len(FACE_ONLY)} face markers: skull-aligned capture {aligned:.4f} mm, "
          f"stabilised export with align = none {head_space:.4f} mm ({head_space / aligned - 1:+.2%}), "
          f"mean face {mean_face:.3f} mm")
    assert abs(head_space / aligned - 1) <= STABILISED_TOL
    bank = train_bank(hmc, "action", 3, 0, n_jobs=1, params={"n_restarts": 1, "n_iter": 5})
    assert bank.save_as(tmp_path / "b")["alignment"] == "none"  # nsa train's summary says so
    prep = Bank.load(tmp_path / "b").preprocessor
    assert prep.align_ == "none" and prep.rigid_ == () and np.isnan(prep.align_residual_mm_)
    # in the canonical head frame, as an aligned model's output is: its mean face on the canonical one
    from nsa.prep.headframe import CANONICAL_FACE

    assert np.sqrt(((prep.mean_face_ - CANONICAL_FACE[indices(FACE_ONLY)]) ** 2).sum(-1).mean()) < 10.0
    aligned_bank = train_bank(ds, "action", 3, 0, n_jobs=1, params={"n_restarts": 1, "n_iter": 5})
    assert aligned_bank.save_as(tmp_path / "a")["alignment"] == "skull"
    assert "prep_align" not in aligned_bank.preprocessor.to_arrays()  # a skull-aligned model's file is as it was
    assert prep.align(takes[0].markers)[1] is None  # no head pose to remove
    from nsa.hmm.takes import features_config, prepare_takes

    with pytest.raises(InputError, match="has align = 'skull' but the model was trained on takes with align = 'none'"):
        prepare_takes([replace(takes[0], align="skull")], prep, features_config())
    # and it drives the head: replay through a retarget of its markers (no skull: no head pose, neck at rest)
    from nsa.cli import build_gate
    from nsa.live.replay import replay
    from sim.rig import FaceRig, fit_retarget

    rig = FaceRig.from_xml_path()
    ret = fit_retarget(rig, n_samples=200, seed=0, markers=FACE_ONLY, kernels=("thin_plate_spline",),
                       smoothings=(0.0,), neighbors=(None,), variances=(0.9999,))
    gate, clock = build_gate("mock", rig.config)
    b = Bank.load(tmp_path / "b")
    s = replay(ds.takes[0].audio, b, ret.with_source(b.preprocessor.mean_face_), gate, tmp_path / "out",
               paced=False, frame_clock=clock)
    assert s["stop_reason"] == "end of clip" and s["frames_played"] == s["frames"] > 0


def test_no_skull_markers_and_no_align_none_is_refused_naming_the_fix(corpus, tmp_path) -> None:
    from nsa.prep.pipeline import Preprocessor

    ds = Dataset.load(corpus)
    m = _head_mapping(tmp_path, FACE_ONLY, '"skull"')
    takes = Dataset(ds.folder, [replace(r, mapping=str(m)) for r in ds.takes]).load_takes()
    with pytest.raises(InputError, match='the takes have none .*align = "none" in the capture mapping') as e:
        Preprocessor().fit(takes)
    assert "\n" not in str(e.value)
    mixed = [replace(tk, align="none") if i == 1 else tk for i, tk in enumerate(ds.load_takes())]
    with pytest.raises(InputError, match=f"take {mixed[1].take_id} has align = 'none' but the first take"):
        Preprocessor().fit(mixed)


@pytest.mark.parametrize("value, match", [('"nome"', "align: expected one of 'skull', 'none', got 'nome'"), ("3", "align")])
def test_a_bad_align_value_is_a_one_line_error_naming_the_field(tmp_path, value, match) -> None:
    from nsa.prep.markers import load_mapping

    with pytest.raises(InputError, match=match) as e:
        load_mapping(_head_mapping(tmp_path, FACE_ONLY, value))
    assert "\n" not in str(e.value) and "align" in str(e.value)
