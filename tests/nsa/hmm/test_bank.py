"""The bank on a real corpus on disk: selection, action classification, synthesis of markers,
files, and the command line around them."""

from __future__ import annotations

import json

import dataclasses

import numpy as np
import pytest

from nsa.dataset import Dataset
from nsa.errors import InputError, ModelFileError
from nsa.research.evaluate import rms_mm
from nsa.hmm.bank import Bank
from nsa.hmm.takes import prepare_takes
from nsa.hmm.synth import PAPER, FixedLagSynthesizer, plus_options


@pytest.fixture(scope="session")
def prepared(small_corpus, small_bank):
    ds = Dataset.load(small_corpus)
    return prepare_takes(ds.load_takes(), small_bank.preprocessor, small_bank.features)


def test_bank_has_one_model_per_person_and_action(small_bank):
    assert sorted(small_bank.names) == ["P01_laugh", "P01_sneeze", "P02_laugh", "P02_sneeze"]
    assert {e.sex for e in small_bank.entries.values()} == {"F", "M"}


def test_selection_and_classification_on_training_audio(small_bank, prepared):
    hits = 0
    for t in prepared:
        scores = small_bank.score(t.A)
        name, margin = small_bank.select(t.A)
        top, second = sorted(scores.values(), reverse=True)[:2]
        assert scores[name] == top and margin == pytest.approx(top - second, rel=1e-12)
        assert all(np.isfinite(v) for v in scores.values())
        action, amargin = small_bank.classify_action(t.A)
        hits += action == t.action
    assert hits >= 0.75 * len(prepared), f"{hits}/{len(prepared)} actions right on training audio"


def test_training_take_is_reproduced_far_better_than_the_mean_face(small_bank, prepared):
    t = prepared[0]
    model = small_bank.model(f"{t.performer}_{t.action}")
    X = small_bank.synthesizer(f"{t.performer}_{t.action}", PAPER).synthesize(t.A)
    mean_face = np.repeat(small_bank.preprocessor.inverse(model.train_visual_.mean(0)[None]),
                          len(t.X), axis=0)
    err, base = rms_mm(X, t.X), rms_mm(mean_face, t.X)
    print(f"own-audio RMS {err:.3f} mm vs mean face {base:.3f} mm")
    assert err < 0.5 * base


def test_fixed_lag_on_real_features_stays_near_offline(small_bank, prepared):
    t = prepared[1]
    name = f"{t.performer}_{t.action}"
    opts = plus_options()
    offline = small_bank.synthesizer(name, dataclasses.replace(opts, gv=False)).synthesize(t.A)  # GV is offline-only
    fl = FixedLagSynthesizer(small_bank.model(name), small_bank.preprocessor, lag=30, options=opts)
    frames = [x for a in t.A if (x := fl.push(a)) is not None]
    online = np.concatenate([np.asarray(frames), fl.flush()])
    assert online.shape == offline.shape
    assert rms_mm(online, offline) < 0.25 * rms_mm(offline, t.X) + 1e-6


def test_bank_round_trip_and_damage(tmp_path, small_bank, prepared):
    folder = tmp_path / "bank"
    target = small_bank.save(folder)
    assert target == folder / "bank.npz" and [p.name for p in folder.iterdir()] == ["bank.npz"]
    A = prepared[2].A
    for path in (folder, target):
        loaded = Bank.load(path)
        assert loaded.names == small_bank.names and loaded.mode == small_bank.mode
        assert loaded.score(A) == small_bank.score(A)
        assert loaded.select(A) == small_bank.select(A)
        assert {n: e.meta for n, e in loaded.entries.items()} == \
            {n: e.meta for n, e in small_bank.entries.items()}
        np.testing.assert_array_equal(loaded.preprocessor.pca_.components_,
                                      small_bank.preprocessor.pca_.components_)
    data = bytearray(target.read_bytes())
    data[len(data) // 2] ^= 0xFF
    target.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="bank.npz"):
        Bank.load(folder)
    with pytest.raises(ModelFileError, match="no bank.npz: not a bank folder"):
        Bank.load(tmp_path)
    (tmp_path / "bank.json").write_text("{}")
    with pytest.raises(ModelFileError, match="older nsa version"):
        Bank.load(tmp_path)


def test_many_models_go_in_one_npz_file(tmp_path, small_bank, prepared):
    out = small_bank.save_as(tmp_path / "b.npz")
    assert out["models"] == 4 and out["file"] == str(tmp_path / "b.npz")
    assert Bank.load(tmp_path / "b.npz").select(prepared[0].A) == small_bank.select(prepared[0].A)


def test_a_model_file_loads_as_a_one_model_bank(tmp_path, small_bank, prepared):
    from nsa.hmm.modelfile import save_model

    e = small_bank.entries["P01_laugh"]
    from nsa.features import front_end_record

    save_model(tmp_path / "old.npz", e.model, small_bank.preprocessor,
               {"name": "P01_laugh", "action": "laugh", "fps": small_bank.fps, "sr": small_bank.sr})
    with pytest.raises(ModelFileError, match="front end 1.*retrain"):  # no front-end record
        Bank.load(tmp_path / "old.npz")
    save_model(tmp_path / "m.npz", e.model, small_bank.preprocessor,
               {"name": "P01_laugh", "action": "laugh", "fps": small_bank.fps, "sr": small_bank.sr,
                "features": front_end_record(small_bank.features)})
    one = Bank.load(tmp_path / "m.npz")
    assert one.names == ["P01_laugh"] and one.entries["P01_laugh"].action == "laugh"
    assert one.score(prepared[0].A) == small_bank.score(prepared[0].A, ["P01_laugh"])
    with pytest.raises(ModelFileError, match="expected a nsa-bank file"):
        from nsa.io.arrayfile import save_arrays

        save_arrays(tmp_path / "r.npz", "nsa-retarget", 2, {"x": np.zeros(2)})
        Bank.load(tmp_path / "r.npz")


def test_unknown_model_name_suggests(small_bank):
    with pytest.raises(InputError, match="did you mean P01_laugh"):
        small_bank.model("P01_lugh")


def test_cli_train_synth_round_trip(tmp_path, small_corpus, capsys):
    from nsa.cli import main
    from nsa.io.mocap import read_motion

    bank_dir = tmp_path / "bank"
    assert main(["train", str(small_corpus), "-o", str(bank_dir), "--mode", "action",
                 "--states", "3", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["models"] == 2 and (bank_dir / "bank.npz").is_file()
    wav = next((small_corpus / "audio").glob("P02_sneeze_*.wav"))
    out = tmp_path / "motion.c3d"
    assert main(["synth", str(bank_dir), str(wav), "-o", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["finite"] and s["model"] in ("laugh", "sneeze")
    motion = read_motion(out)
    assert motion.points.shape == (s["frames"], 30, 3) and np.isfinite(motion.points).all()


def test_cli_bad_input_is_one_line(tmp_path, capsys):
    from nsa.cli import main

    assert main(["synth", str(tmp_path / "nope"), str(tmp_path / "x.wav"), "-o",
                 str(tmp_path / "o.c3d")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no such bank file" in err


@pytest.mark.parametrize("kind", ["silence", "clipped noise", "short"])
def test_awkward_real_audio_gives_bounded_motion(small_bank, kind, rng, caplog):
    import logging

    sr = small_bank.sr
    samples = {"silence": np.zeros(sr), "clipped noise": np.clip(rng.normal(size=sr) * 5, -1, 1),
               "short": rng.normal(size=sr // 60 * 3) * 0.1}[kind].astype(np.float32)
    A = small_bank.audio_features(samples)
    assert np.isfinite(A).all()
    V_all = np.concatenate([e.model.train_visual_ for e in small_bank.entries.values()])
    with caplog.at_level(logging.WARNING):
        for opts in (PAPER, plus_options()):
            X, name, margin = small_bank.synthesize(A, opts)
            assert X.shape == (len(A), 30, 3) and np.isfinite(X).all()
            V = small_bank.preprocessor.pca_.transform(X.reshape(len(X), -1))
            assert (V >= V_all.min(0) - 1e-6).all() and (V <= V_all.max(0) + 1e-6).all()
    if kind == "clipped noise":
        # Stationary noise, however loud, is the background under front end 2: its energy sits
        # at the tracked floor (the events and the bank see no sound), not far outside the models.
        assert (A[:, 0] * 10 / np.log(10) < 3.0).all()
