"""MAP adaptation of a bank's audio: posteriors equal hmmlearn's, adapted models fit new voices
through a new microphone better on held-out clips, the visual side is bit-identical, a huge
relevance changes nothing, and the adapted bank is an ordinary bank file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.signal import lfilter

from nsa.hmm.adapt import adapt_bank, adapt_bank_features, adapt_model, state_posteriors
from nsa.hmm.bank import Bank


def test_posteriors_match_hmmlearn(small_bank) -> None:
    from hmmlearn.hmm import GaussianHMM

    m = next(iter(small_bank.entries.values())).model
    A = m.train_audio_[: m.lengths_[0]]
    ref = GaussianHMM(n_components=m.n_states, covariance_type="full", init_params="", params="")
    ref.startprob_, ref.transmat_ = m.startprob_, m.transmat_
    ref.means_, ref.covars_ = m.audio_means_, m.audio_covars_
    np.testing.assert_allclose(state_posteriors(m, A), ref.predict_proba(A), atol=1e-8)


@pytest.fixture(scope="module")
def new_voices(tmp_path_factory, small_bank):
    """Unseen performers' takes through a tilted 8 kHz microphone, split in two halves."""
    from nsa.corpus import make_corpus
    from nsa.dataset import Dataset
    from nsa.io.audio import resample

    corpus = make_corpus(tmp_path_factory.mktemp("voices") / "c", performers=4, takes=2, seed=11,
                         actions=("laugh", "sneeze"), channel="none", workers=1)
    ds = Dataset.load(corpus)
    clips = []
    for rec in ds.takes:
        x = ds.load_take(rec).audio.astype(float)
        x = lfilter([1.0, -0.8], [1.0], resample(resample(x, 48000, 8000), 8000, 48000))
        clips.append((small_bank.audio_features(x.astype(np.float32)), rec.action, rec.performer))
    adapt = [(A, a) for A, a, p in clips if p in ("P01", "P02")]
    test = [(A, a) for A, a, p in clips if p in ("P03", "P04")]
    return adapt, test


def _fit(bank, clips) -> float:
    """Mean per-frame log-likelihood of each clip under the best model of its own action."""
    out = []
    for A, act in clips:
        names = [n for n, e in bank.entries.items() if e.action == act]
        out.append(max(bank.score(A, names).values()) / len(A))
    return float(np.mean(out))


def test_adaptation_fits_held_out_voices_better(small_bank, new_voices, tmp_path) -> None:
    adapt, test = new_voices
    adapted = adapt_bank_features(small_bank, adapt)
    before, after = _fit(small_bank, test), _fit(adapted, test)
    acc = lambda b: np.mean([b.classify_action(A)[0] == a for A, a in test])  # noqa: E731
    print(f"held-out log-likelihood per frame {before:.2f} -> {after:.2f}; "
          f"accuracy {acc(small_bank):.2f} -> {acc(adapted):.2f}")
    assert after > before + 1.0
    assert acc(adapted) >= acc(small_bank)
    for name, e in small_bank.entries.items():
        a, b = e.model, adapted.entries[name].model
        for k in ("means_", "covars_", "transmat_", "startprob_", "train_visual_", "labels_"):
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=f"{name}.{k}")
        assert not np.allclose(a.audio_means_, b.audio_means_)
        assert adapted.entries[name].meta["adapted"]["clips"] == 2 * 2  # its action's clips
    # the adapted bank is an ordinary bank file
    loaded = Bank.load(adapted.save(tmp_path / "adapted"))
    for name, e in adapted.entries.items():
        np.testing.assert_allclose(loaded.model(name).audio_means_, e.model.audio_means_)


def test_the_prior_weight_decides(small_bank, new_voices) -> None:
    adapt, _ = new_voices
    m = small_bank.model(next(iter(small_bank.entries)))
    A = [x for x, _ in adapt]
    stiff = adapt_model(m, A, relevance=1e12)
    np.testing.assert_allclose(stiff.audio_means_, m.audio_means_, atol=1e-6)
    loose = adapt_model(m, A, relevance=1.0)
    moved = np.abs(loose.audio_means_ - m.audio_means_).max()
    mid = np.abs(adapt_model(m, A, relevance=100.0).audio_means_ - m.audio_means_).max()
    assert moved > mid > 0


def test_unlabelled_and_bad_folders(small_bank, tmp_path) -> None:
    import soundfile as sf

    from nsa.errors import InputError

    with pytest.raises(InputError, match="no audio clips"):
        adapt_bank(small_bank, tmp_path)
    with pytest.raises(InputError, match="unknown label"):
        adapt_bank_features(small_bank, [(np.zeros((10, 13)), "giggle")])
    rng = np.random.default_rng(0)
    sf.write(tmp_path / "clip.wav", rng.normal(0, 0.05, 48000).astype(np.float32), 48000)
    adapted, summary = adapt_bank(small_bank, tmp_path)  # unlabelled: the bank picks the action
    assert summary["clips"] == 1 and summary["labelled"] == 0 and summary["models_adapted"] >= 1


def test_a_folder_that_is_not_an_action_is_said_to_be_skipped(small_bank, tmp_path, caplog) -> None:
    # a user's cough/ next to laugh/ used to vanish without a word (the summary just counted fewer clips)
    import logging

    import soundfile as sf

    rng = np.random.default_rng(0)
    for label in ("laugh", "cough"):
        (tmp_path / label).mkdir()
        sf.write(tmp_path / label / "a.wav", rng.normal(0, 0.05, 48000).astype(np.float32), 48000)
    with caplog.at_level(logging.WARNING, logger="nsa.hmm.adapt"):
        _, summary = adapt_bank(small_bank, tmp_path)
    assert summary["clips"] == summary["labelled"] == 1
    said = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    skips = [m for m in said if "skipping" in m]
    assert len(skips) == 1 and "skipping cough/ (1 clips)" in skips[0], said
    # the commands it sends the user to, with this folder: both train a non-action sub-folder as other
    assert f"nsa enroll --from '{tmp_path}'" in skips[0] and f"nsa detect train '{tmp_path}'" in skips[0], said
    # and the one laugh clip teaches the classifier nothing: said too (test_the_classifier_...)
    assert len(said) == 2 and "keeps the default classifier" in said[1], said


def _noise_burst(rng, sr: int = 48000, seconds: float = 1.0, level: float = 0.05) -> np.ndarray:
    """A sound with an onset: quiet, then a burst of noise, then quiet (a clip as a user trims it)."""
    x = rng.normal(0, level / 100, int(sr * seconds))
    a, b = int(0.3 * sr * seconds), int(0.7 * sr * seconds)
    x[a:b] += rng.normal(0, level, b - a)
    return x.astype(np.float32)


@pytest.mark.parametrize("name,meant", [("Laugh", "laugh"), ("yawns", "yawn"), ("crying", "cry"),
                                        ("sneze", "sneeze"), ("SNEEZE", "sneeze")])
def test_a_label_folder_named_nearly_right_is_an_error_naming_it(small_bank, tmp_path, name, meant) -> None:
    """`yawns/` was skipped as a sound that is none of the actions (a warning sending the user to
    `nsa enroll`): the adapted bank lacked the user's yawns. Now one line naming the folder, nothing written."""
    import soundfile as sf

    from nsa.errors import InputError

    rng = np.random.default_rng(1)
    print("[seed] 1")
    for label in ("laugh", name):
        (tmp_path / label).mkdir()
        sf.write(tmp_path / label / "a.wav", _noise_burst(rng), 48000)
    with pytest.raises(InputError) as e:
        adapt_bank(small_bank, tmp_path)
    msg = str(e.value)
    assert len(msg.splitlines()) == 1 and str(tmp_path / name) in msg and f"rename it {meant}/" in msg, msg


def test_what_is_not_a_label_is_no_near_miss() -> None:
    from nsa.io.audio_folders import label_near_miss

    for name in ("laugh", "cry", "sneeze", "yawn", "other", "cough", "snore", "sigh", "breath", "dawn", "yarn",
                 "crickets", "crash", "speech", "music", "knock"):
        assert label_near_miss(name) is None, name


def test_files_that_are_not_clips_are_named_and_hidden_ones_ignored(small_bank, tmp_path, caplog) -> None:
    """A notes.txt was left out without a word; macOS's `._a.wav` twin (4 KB of metadata under a .wav
    name, beside every file it copies to a stick) stopped the run as an unreadable WAV."""
    import logging

    import soundfile as sf

    rng = np.random.default_rng(2)
    print("[seed] 2")
    (tmp_path / "laugh").mkdir()
    sf.write(tmp_path / "laugh" / "a.wav", _noise_burst(rng), 48000)
    (tmp_path / "laugh" / "._a.wav").write_bytes(b"\x00\x05\x16\x07" + bytes(4092))
    (tmp_path / "laugh" / ".DS_Store").write_bytes(bytes(16))
    (tmp_path / "laugh" / "notes.txt").write_text("my laughs")
    (tmp_path / "laugh" / "take.caf").write_bytes(bytes(64))
    with caplog.at_level(logging.WARNING, logger="nsa"):
        _, summary = adapt_bank(small_bank, tmp_path)
    assert summary["clips"] == summary["labelled"] == 1 and summary["skipped"] == []
    said = [r.getMessage() for r in caplog.records if "not audio nsa reads" in r.getMessage()]
    assert len(said) == 1 and "2 file(s)" in said[0] and "notes.txt" in said[0] and "take.caf" in said[0], said
    assert "._a.wav" not in said[0] and ".DS_Store" not in said[0]


def test_a_silent_or_too_short_clip_is_skipped_and_named(small_bank, tmp_path, caplog) -> None:
    """Three seconds of digital silence in laugh/ were adapted in as a laugh (and stored for the
    classifier); a 20 ms click was dropped without a word (the summary counted one clip fewer)."""
    import logging

    import soundfile as sf

    from nsa.errors import InputError

    rng = np.random.default_rng(3)
    print("[seed] 3")
    (tmp_path / "laugh").mkdir()
    sf.write(tmp_path / "laugh" / "a.wav", _noise_burst(rng), 48000)
    sf.write(tmp_path / "laugh" / "silence.wav", np.zeros(3 * 48000, np.float32), 48000)
    sf.write(tmp_path / "laugh" / "hiss.wav", rng.normal(0, 10 ** (-75 / 20) / 3, 48000).astype(np.float32), 48000)
    sf.write(tmp_path / "laugh" / "click.wav", (0.3 * rng.standard_normal(320)).astype(np.float32), 16000)
    with caplog.at_level(logging.WARNING, logger="nsa.hmm.adapt"):
        adapted, summary = adapt_bank(small_bank, tmp_path)
    assert summary["clips"] == summary["labelled"] == 1
    why = {Path(s["clip"]).name: s["why"] for s in summary["skipped"]}
    assert set(why) == {"silence.wav", "hiss.wav", "click.wav"}, why
    assert "every sample is zero" in why["silence.wav"] and "below the front end's -70 dBFS" in why["hiss.wav"]
    assert "20 ms long" in why["click.wav"]
    said = " ".join(r.getMessage() for r in caplog.records)
    assert all(str(tmp_path / "laugh" / n) in said for n in why), said
    assert adapted.adaptation is not None and len(adapted.adaptation.labels) == 1  # the silence is not stored
    for n in ("a.wav",):
        (tmp_path / "laugh" / n).unlink()
    with pytest.raises(InputError, match="none of the 3 clips can be adapted to"):
        adapt_bank(small_bank, tmp_path)


def test_a_steady_or_tightly_trimmed_sound_is_not_called_silence(small_bank, tmp_path) -> None:
    """Only the samples decide silence: a clip that starts on its loudest frame, or a steady noise,
    has no frame above its own tracked floor and is still adapted to."""
    import soundfile as sf

    rng = np.random.default_rng(4)
    print("[seed] 4")
    (tmp_path / "laugh").mkdir()
    decay = (rng.normal(0, 0.2, 48000) * np.exp(-np.arange(48000) / 8000)).astype(np.float32)
    sf.write(tmp_path / "laugh" / "trimmed.wav", decay, 48000)
    sf.write(tmp_path / "laugh" / "steady.wav", rng.normal(0, 0.05, 48000).astype(np.float32), 48000)
    _, summary = adapt_bank(small_bank, tmp_path)
    assert summary["clips"] == 2 and summary["skipped"] == []


@pytest.mark.parametrize("counts,learnt", [({"laugh": 3, "sneeze": 3}, ["laugh", "sneeze"]),
                                           ({"laugh": 3, "sneeze": 1}, []),
                                           ({"laugh": 4}, [])])
def test_the_user_is_told_when_the_classifier_does_not_learn_their_clips(small_bank, tmp_path, caplog,
                                                                         counts, learnt) -> None:
    """The classifier replay and live use learns a user's clips only with 3 of each of two actions;
    with a laugh folder of 8 and one cry the adapted bank kept the synthetic-voice classifier, and
    a user's own laugh replayed as a cry with nothing said."""
    import logging

    import soundfile as sf

    from nsa.hmm.bank_classifier import adaptation_clips as classifier_clips

    rng = np.random.default_rng(5)
    print("[seed] 5")
    for label, n in counts.items():
        (tmp_path / label).mkdir()
        for i in range(n):
            sf.write(tmp_path / label / f"{i}.wav", _noise_burst(rng), 48000)
    with caplog.at_level(logging.WARNING, logger="nsa.hmm.adapt"):
        adapted, summary = adapt_bank(small_bank, tmp_path)
    assert summary["classifier_actions"] == learnt == sorted(set(classifier_clips(adapted)[1]))
    said = [r.getMessage() for r in caplog.records if "classifier" in r.getMessage()]
    if learnt:
        # it has no `other`: the default classifier's speech and background gates are not attached to it
        assert len(said) == 1 and "knows only laugh, sneeze and no 'other'" in said[0] and "nsa enroll" in said[0], said
    else:
        have = ", ".join(f"{a} {counts.get(a, 0)}" for a in ("laugh", "sneeze"))
        assert len(said) == 1 and "keeps the default classifier" in said[0] and f"(here: {have})" in said[0], said


def test_an_empty_label_folder_is_said(small_bank, tmp_path, caplog) -> None:
    import logging

    import soundfile as sf

    rng = np.random.default_rng(6)
    print("[seed] 6")
    (tmp_path / "laugh").mkdir()
    (tmp_path / "sneeze").mkdir()
    sf.write(tmp_path / "laugh" / "a.wav", _noise_burst(rng), 48000)
    with caplog.at_level(logging.WARNING, logger="nsa.hmm.adapt"):
        adapt_bank(small_bank, tmp_path)
    said = [r.getMessage() for r in caplog.records if "no clips in it" in r.getMessage()]
    assert len(said) == 1 and str(tmp_path / "sneeze") in said[0] and "sneeze models are not adapted" in said[0]


def test_speaker_normalisation_removes_a_fixed_filter_and_keeps_the_energy(small_bank, rng) -> None:
    """A fixed channel filter is a constant cepstral offset, a louder or more expressive voice a
    wider spread: copies of a clip that differ by an offset (and, for ``cmvn``, a scale) normalise
    to the same features, whose active frames' mean (and spread) is the bank's reference; the
    energy column is untouched."""
    from nsa.hmm.adapt import ACTIVE_NATS, reference_cepstra, speaker_normalised

    m = next(iter(small_bank.entries.values())).model
    A = m.train_audio_[: m.lengths_[0]].copy()
    ref = reference_cepstra(small_bank)
    assert ref.shape == (2, A.shape[1] - 1) and np.all(ref[1] > 0)
    tilt = np.r_[0.0, rng.normal(0, 2.0, A.shape[1] - 1)]
    gain = np.r_[1.0, rng.uniform(0.5, 2.0, A.shape[1] - 1)]
    on = A[:, 0] >= ACTIVE_NATS
    assert on.sum() >= 3
    for how, other in (("mean", A + tilt), ("cmvn", A * gain + tilt)):
        a, b = speaker_normalised(A, ref, how), speaker_normalised(other, ref, how)
        np.testing.assert_allclose(a, b, atol=1e-9)
        np.testing.assert_array_equal(a[:, 0], A[:, 0])
        np.testing.assert_allclose(a[on, 1:].mean(axis=0), ref[0], atol=1e-9)
    np.testing.assert_allclose(speaker_normalised(A, ref, "cmvn")[on, 1:].std(axis=0), ref[1], rtol=1e-9)
    np.testing.assert_array_equal(speaker_normalised(A, ref, "none"), A)
    with pytest.raises(ValueError, match="how must be"):
        speaker_normalised(A, ref, "per-speaker")


def test_speaker_normalisation_lets_map_learn_the_action_not_the_microphone(small_bank, new_voices, tmp_path) -> None:
    """Each action's adaptation clips come through its own microphone (a constant cepstral
    offset), as when every speaker of a user's folder says one action: plain MAP teaches each
    action's models its microphone, and a held-out clip through the other action's microphone
    goes to the other action. Normalising every clip first (``speaker_normalised``), or adapting
    and scoring through per-clip offsets estimated against the models
    (``nsa.research.speaker_bias``), adapts and scores the action, not the microphone."""
    from nsa.hmm.adapt import reference_cepstra, speaker_normalised
    from nsa.research.speaker_bias import bias_adapted_bank, bias_scores, ml_bias

    adapt, test = new_voices
    d = adapt[0][0].shape[1]
    # large offsets: they must outweigh MAP's prior (relevance) and the two actions' own difference
    mic = {"laugh": np.r_[0.0, np.full(d - 1, 6.0)], "sneeze": np.r_[0.0, np.full(d - 1, -6.0)]}
    other = {"laugh": "sneeze", "sneeze": "laugh"}
    ref = reference_cepstra(small_bank)

    def accuracy(how: str) -> float:
        bank = adapt_bank_features(small_bank, [(speaker_normalised(A + mic[a], ref, how), a) for A, a in adapt])
        return float(np.mean([bank.classify_action(speaker_normalised(A + mic[other[a]], ref, how))[0] == a
                              for A, a in test]))

    def bias_accuracy() -> float:
        bank = bias_adapted_bank(small_bank, [(A + mic[a], a) for A, a in adapt])
        loaded = Bank.load(bank.save(tmp_path / "bias_adapted"))  # still an ordinary bank file
        np.testing.assert_array_equal(loaded.model(bank.names[0]).audio_means_, bank.model(bank.names[0]).audio_means_)
        right = 0
        for A, a in test:
            s = bias_scores(bank, A + mic[other[a]])
            right += bank.entries[max(s, key=s.__getitem__)].action == a
        return right / len(test)

    plain, normalised, biased = accuracy("none"), accuracy("mean"), bias_accuracy()
    print(f"[crossed microphones] plain MAP {plain:.2f}, speaker-normalised {normalised:.2f}, "
          f"per-clip ML offsets {biased:.2f}")
    assert plain <= 0.5
    assert normalised >= 0.75 and normalised >= plain + 0.25
    assert biased >= 0.75 and biased >= plain + 0.25
    # the offset is shift-equivariant: a fixed filter changes nothing the model sees
    m = next(iter(small_bank.entries.values())).model
    A = test[0][0]
    np.testing.assert_allclose(ml_bias(m, A + mic["laugh"]) - ml_bias(m, A), mic["laugh"], atol=1e-6)


def test_nsa_adapt_json_has_the_documented_keys_and_a_bad_folder_writes_nothing(small_bank, tmp_path, capsys) -> None:
    import json

    import soundfile as sf

    from nsa.cli import main
    from tests.nsa.live.test_json_docs import _check, _section

    rng = np.random.default_rng(7)
    print("[seed] 7")
    bank = small_bank.save(tmp_path / "bank.npz")
    clips = tmp_path / "my clips ü"
    for label, n in (("laugh", 3), ("sneeze", 3)):
        (clips / label).mkdir(parents=True)
        for i in range(n):
            sf.write(clips / label / f"{i}.wav", _noise_burst(rng), 48000)
    sf.write(clips / "laugh" / "silence.wav", np.zeros(48000, np.float32), 48000)
    capsys.readouterr()
    assert main(["-q", "adapt", str(bank), str(clips), "-o", str(tmp_path / "out.npz"), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    _check(doc, _section("`nsa adapt"), "nsa adapt")
    assert doc["clips"] == 6 and doc["classifier_actions"] == ["laugh", "sneeze"]
    assert [Path(s["clip"]).name for s in doc["skipped"]] == ["silence.wav"]
    (clips / "laugh").rename(clips / "Laughs")
    assert main(["-q", "adapt", str(bank), str(clips), "-o", str(tmp_path / "out2.npz")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Laughs" in err and "rename it laugh/" in err, err
    assert not (tmp_path / "out2.npz").exists() and sorted(p.name for p in tmp_path.iterdir()) == [
        "bank.npz", "my clips ü", "out.npz"]


def test_adapting_an_adapted_bank_counts_only_the_models_this_run_adapted(small_bank, tmp_path) -> None:
    """The count read every model an earlier run had adapted: one unlabelled clip on an adapted bank
    said "adapted 32 of 32 models" where only its action's models took it."""
    import soundfile as sf

    rng = np.random.default_rng(8)
    print("[seed] 8")
    for label in ("laugh", "sneeze"):
        (tmp_path / "first" / label).mkdir(parents=True)
        sf.write(tmp_path / "first" / label / "a.wav", _noise_burst(rng), 48000)
    once, summary = adapt_bank(small_bank, tmp_path / "first")
    assert summary["models_adapted"] == len(small_bank)
    (tmp_path / "second").mkdir()
    sf.write(tmp_path / "second" / "b.wav", _noise_burst(rng), 48000)
    twice, summary = adapt_bank(once, tmp_path / "second")
    changed = [n for n in once.entries if not np.array_equal(once.model(n).audio_means_, twice.model(n).audio_means_)]
    picked = {twice.entries[n].action for n in changed}
    assert summary["models_adapted"] == len(changed) < len(small_bank) and len(picked) == 1, (changed, summary)


def test_a_label_folder_given_itself_is_said_to_be_unlabelled(small_bank, tmp_path, caplog) -> None:
    """`nsa adapt BANK my_clips/cry` reads as "these are cries", but clips directly in the folder are
    unlabelled: the bank picks each one's action. Said, with the folder to give instead."""
    import logging

    import soundfile as sf

    rng = np.random.default_rng(9)
    print("[seed] 9")
    (tmp_path / "sneeze").mkdir()
    sf.write(tmp_path / "sneeze" / "a.wav", _noise_burst(rng), 48000)
    with caplog.at_level(logging.WARNING, logger="nsa.hmm.adapt"):
        _, summary = adapt_bank(small_bank, tmp_path / "sneeze")
    assert summary["labelled"] == 0
    said = [r.getMessage() for r in caplog.records if "unlabelled" in r.getMessage()]
    assert len(said) == 1 and f"give the folder above it ('{tmp_path}')" in said[0], said
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="nsa.hmm.adapt"):
        _, summary = adapt_bank(small_bank, tmp_path)   # the folder above: labelled, nothing said
    assert summary["labelled"] == 1 and not [r for r in caplog.records if "unlabelled" in r.getMessage()]


@pytest.mark.parametrize("name,motion", [("default", "markers"), ("default-tracks", "tracks")])
def test_nsa_adapt_takes_either_default_bank_by_name(small_bank, tmp_path, monkeypatch, name, motion) -> None:
    """`nsa synth`, replay and live take `default-tracks` (the blendshape bank an avatar runs on); `nsa
    adapt default-tracks` was "no such bank file"."""
    import soundfile as sf

    import nsa.hmm.train
    from nsa.cli import main

    asked = []
    monkeypatch.setattr(nsa.hmm.train, "default_bank", lambda **k: asked.append(k["motion"]) or small_bank)
    rng = np.random.default_rng(10)
    print("[seed] 10")
    (tmp_path / "laugh").mkdir()
    sf.write(tmp_path / "laugh" / "a.wav", _noise_burst(rng), 48000)
    assert main(["-q", "adapt", name, str(tmp_path), "-o", str(tmp_path / "out.npz")]) == 0
    assert asked == [motion] and Bank.load(tmp_path / "out.npz").names == small_bank.names
