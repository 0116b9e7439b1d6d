"""Real captures in ../shared/data: AnimFace markers (41, cm, 60 fps) and Haskins EMA (100 Hz, mm)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from nsa.dataset import common_length
from nsa.features import frame_count, mfcc
from nsa.io.audio import load_audio
from nsa.io.mocap import read_marker_csv, read_tracks
from nsa.prep.markers import load_markers
from nsa.markers import MARKER_NAMES, RIGID_MARKERS, indices
from nsa.prep.align import head_motion_spread
from nsa.prep.pipeline import Preprocessor

MOCAP = ("JawMoCap", "CheeksMoCap", "EyebrowsMoCap", "NoseMoCap")


@pytest.fixture(scope="module")
def animface(shared_data):
    return {n: load_markers(shared_data / "mocap" / f"{n}.csv") for n in MOCAP}


def test_animface_imports_in_mm_on_canonical_markers(shared_data, animface) -> None:
    raw = read_marker_csv(shared_data / "mocap" / "JawMoCap.csv")
    assert len(raw.names) == 41 and raw.fps == 60
    for name, m in animface.items():
        assert m.names == MARKER_NAMES and m.points.shape[1:] == (30, 3)
        assert np.isfinite(m.points).all()
        height = np.ptp(m.points[0, :, 1])  # forehead to chin: a face, in mm (the file is cm)
        assert 150 < height < 250, name
    np.testing.assert_allclose(animface["JawMoCap"].points[0, 0], 10 * raw.marker("ForeHead_L")[0])


def test_animface_resamples(shared_data) -> None:
    m50 = load_markers(shared_data / "mocap" / "JawMoCap.csv", fps=50)
    m60 = load_markers(shared_data / "mocap" / "JawMoCap.csv")
    assert m50.fps == 50 and m50.n_frames == int(np.floor((m60.n_frames - 1) * 50 / 60)) + 1
    # the same instant (t = 6 s) in both
    np.testing.assert_allclose(m50.points[300], m60.points[360], atol=0.5)


def test_animface_aligns_and_pca(animface) -> None:
    takes = [SimpleNamespace(markers=m.points, performer="AF") for m in animface.values()]
    prep = Preprocessor().fit(takes)
    rigid = indices(RIGID_MARKERS)
    for name, m in animface.items():
        aligned, sim = prep.align(m.points)
        before, after = head_motion_spread(m.points, rigid), head_motion_spread(aligned, rigid)
        print(f"{name}: skull-marker spread {before:.2f} -> {after:.2f} mm, "
              f"median residual {np.median(sim.residual_mm):.2f} mm")
        assert after < before
        assert np.median(sim.residual_mm) < 2.0
    assert prep.pca_.explained_variance_ratio_.sum() >= 0.95
    V = prep.transform(animface["JawMoCap"].points, "AF")
    err = np.sqrt(((prep.inverse(V) - prep.normalise_markers(animface["JawMoCap"].points, "AF")) ** 2)
                  .sum(axis=2).mean())
    print(f"{prep.n_components_} components; Jaw reconstruction RMS {err:.3f} mm")
    assert err < 1.5


@pytest.mark.parametrize("speaker", ["F01", "M01"])
def test_ema_imports_resamples_and_lines_up_with_audio(shared_data, speaker: str) -> None:
    """Haskins EMA comes head-corrected: the acquisition subtracts head motion with reference
    sensors on the skull and ships positions in the head's occlusal-plane frame, and the file
    carries no skull sensor. So there is nothing left to align (a similarity fitted on lip and jaw
    sensors would fold articulation into "pose"); what is checked is import, resampling and
    synchrony with the audio."""
    stem = shared_data / "ema" / f"{speaker}_B01_S01_R01_N"
    csv = stem.with_name(stem.name + "_ema_100Hz.csv")
    tracks = read_tracks(csv)
    assert tracks.fps == 100 and tracks.values.shape[1] == 48  # 8 sensors x (xyz + 3 orientation)
    m = load_markers(csv, fps=60, mapping="ema_haskins")
    assert m.names == ("UL_C", "LL_C", "MC_L", "CHIN", "JAW_L") and m.fps == 60
    raw = read_marker_csv(csv)
    assert raw.fps == 100
    expected = int(np.floor((raw.n_frames - 1) * 0.6)) + 1
    assert m.n_frames == expected
    audio = load_audio(stem.with_name(stem.name + "_audio.wav"), 48000)
    assert audio.source_sr == 44100
    n = common_length(frame_count(audio.samples.size, 48000, 60), m.n_frames, 60, path=csv)
    assert abs(n - m.n_frames) <= 2
    A = mfcc(audio.samples, 48000, 60, n_frames=n)
    assert A.shape == (n, 13) and np.isfinite(A).all()
    pts = m.points[:n]
    lips_range = np.ptp(pts[:, 1, 1])  # lower lip vertical travel, mm
    print(f"{speaker}: {n} frames, lower-lip travel {lips_range:.1f} mm")
    assert 2.0 < lips_range < 40.0


def test_real_nonverbal_audio_imports(shared_data) -> None:
    """Phone recordings at 16 kHz: resampled to 48 kHz, one finite MFCC row per 60 fps frame."""
    import csv

    rows = list(csv.DictReader((shared_data / "nonverbal" / "manifest.csv").open()))
    picked = {}
    for r in rows:
        picked.setdefault(r["label"], r)
    for label, r in sorted(picked.items()):
        a = load_audio(shared_data / "nonverbal" / r["file"], 48000)
        assert a.source_sr == int(r["sample_rate"]) and a.sr == 48000
        assert a.duration == pytest.approx(float(r["duration_s"]), abs=0.05)
        A = mfcc(a.samples, a.sr, 60)
        assert A.shape == (frame_count(a.samples.size, 48000, 60), 13)
        assert np.isfinite(A).all(), label
