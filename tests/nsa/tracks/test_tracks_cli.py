"""A tracks data set through the CLI: `nsa corpus make --motion tracks`, `nsa train`, `nsa synth`
(the CSV it writes round-trips through read_tracks) and `nsa eval` (every method, track units)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nsa.cli import main
from nsa.corpus.tracks import TRACK_CHANNELS
from nsa.dataset import Dataset
from nsa.io.mocap import read_tracks
from nsa.research.evaluate import METHODS


@pytest.fixture(scope="module")
def tracks_corpus(tmp_path_factory):
    out = tmp_path_factory.mktemp("tracks") / "c"
    assert main(["-q", "corpus", "make", str(out), "--performers", "2", "--takes", "2", "--seed", "0",
                 "--motion", "tracks"]) == 0
    return out


def test_tracks_corpus_is_an_ordinary_data_set(tracks_corpus) -> None:
    ds = Dataset.load(tracks_corpus)
    assert len(ds) == 16 and ds.performers == ["P01", "P02"]
    tk = ds.load_take(ds.takes[0])
    assert tk.kind == "tracks" and tk.channels == TRACK_CHANNELS
    assert tk.tracks.min() >= 0 and tk.tracks.max() <= 1
    jaw = tk.tracks[:, TRACK_CHANNELS.index("jawOpen")]
    assert jaw.max() > 0.2  # a laugh opens the jaw


# ~5 s idle, ~15 s at load 15: the real `nsa train` (8 models) is what is being tested
def test_train_synth_round_trip(tracks_corpus, tmp_path, capsys) -> None:
    bank = tmp_path / "bank"
    assert main(["-q", "train", str(tracks_corpus), "-o", str(bank), "--states", "3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["models"] == 8
    wav = tracks_corpus / "audio" / "P01_laugh_02.wav"
    out = tmp_path / "out.csv"
    assert main(["-q", "synth", str(bank), str(wav), "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    back = read_tracks(out)
    assert back.names == TRACK_CHANNELS and len(back.values) == summary["frames"] > 60
    assert summary["kind"] == "tracks" and np.isfinite(back.values).all()
    # ARKit weights stay in ARKit's 0..1 (the synthesis overshoots a little; engines expect the range)
    assert back.values.min() >= 0.0 and back.values.max() <= 1.0, (back.values.min(), back.values.max())
    # the model records its kind: a marker output format is refused in one line
    assert main(["synth", str(bank), str(wav), "-o", str(tmp_path / "x.c3d")]) == 1
    err = capsys.readouterr().err.strip()
    assert "tracks" in err and "\n" not in err and not (tmp_path / "x.c3d").exists()
    # --live-link: the same synthesis in Live Link Face's layout, read back as the app's export is
    llf = tmp_path / "out.llf.csv"
    assert main(["-q", "synth", str(bank), str(wav), "-o", str(llf), "--live-link"]) == 0
    assert llf.read_text().startswith("Timecode,BlendShapeCount,EyeBlinkLeft,")
    again = read_tracks(llf)
    col = {n.lower(): j for j, n in enumerate(again.names)}
    ours = np.stack([again.values[:, col[n.lower()]] for n in TRACK_CHANNELS], axis=1)
    assert again.fps == 60 and ours.shape == back.values.shape
    np.testing.assert_allclose(ours, back.values, rtol=1e-5, atol=1e-6)


@pytest.mark.slow  # ~15-30 s: the quick protocol's T1, T2, T3 and K sweep on 16 takes
def test_eval_reports_every_method_in_track_units(tracks_corpus, tmp_path, capsys) -> None:
    js = tmp_path / "eval.json"
    assert main(["-q", "eval", str(tracks_corpus), "--protocol", "quick", "--json", str(js)]) == 0
    res = json.loads(js.read_text())
    assert res["kind"] == "tracks" and res["channels"] == list(TRACK_CHANNELS)
    s = res["summary"]
    assert set(s) == set(METHODS)
    for m in METHODS:
        assert {"T1_mean_rms_mm", "T2_mean_rms_mm", "T3_best_mean_rms_mm"} <= set(s[m])
        assert set(res["per_channel"][m]["T1"]) == set(TRACK_CHANNELS)
    mean_face = s["mean_face"]["T1_mean_rms_mm"]
    assert 0 < mean_face < 0.5  # weight units, not mm
    assert s["avhmm+"]["T1_mean_rms_mm"] < mean_face and s["knn"]["T1_mean_rms_mm"] < mean_face
    # the per-channel RMS is consistent with the overall one (root of the mean of squares)
    pc = np.array(list(res["per_channel"]["mean_face"]["T1"].values()))
    assert abs(np.sqrt((pc ** 2).mean()) - mean_face) < 0.2 * mean_face


def test_corpus_show_plots_a_tracks_take(tracks_corpus, tmp_path, capsys) -> None:
    png = tmp_path / "take.png"
    assert main(["-q", "corpus", "show", str(tracks_corpus / "P02_yawn_01"), "-o", str(png), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["pca_components"] >= 1
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
