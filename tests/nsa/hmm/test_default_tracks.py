"""The default blendshape bank (MODEL ``default-tracks``): the default corpus recipe made with
``motion="tracks"``, trained once and cached; its actions chosen by THE default classifier, the
markers default bank's file, because the two corpora hold the same audio byte for byte and the
classifier is keyed on the training audio (tests/nsa/hmm/test_classifier_key.py).

The cheap tests shrink the recipe (``nsa.corpus.default_corpus`` at 1 performer x 1 take) and
cache into a temporary folder; the one slow test runs ``nsa synth default-tracks`` on the real
recipe and the user's cache.
"""

from __future__ import annotations

import filecmp
import inspect
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import soundfile as sf

import nsa.corpus
import nsa.hmm.bank_classifier as bank_classifier
import nsa.hmm.train as train
from nsa.arkit import ARKIT_NAMES, arkit_name
from nsa.cli import main
from nsa.io.mocap import read_tracks
from nsa.prep.tracks import TracksPreprocessor, preprocessor_kind

TINY = {"performers": 1, "takes": 1}


def arkit_weights(path: Path) -> np.ndarray:
    """(T, 52) ARKit weights of a Live Link Face CSV, in ``ARKIT_NAMES`` order (all 52 present)."""
    tracks = read_tracks(path)
    names = [arkit_name(n) for n in tracks.names]  # Live Link Face writes EyeBlinkLeft for eyeBlinkLeft
    assert set(ARKIT_NAMES) <= set(names), tracks.names
    values = np.asarray(tracks.values).reshape(len(tracks.values), len(names))
    return values[:, [names.index(n) for n in ARKIT_NAMES]]


@pytest.fixture(scope="module")
def tiny_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("default_tracks") / "cache"


@pytest.fixture
def tiny_recipe(tiny_cache: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    """Every default bank trained on a 1 x 1 default corpus, cached in ``tiny_cache`` (shared by
    this module's tests); the number of banks trained in this test, by motion."""
    return _tiny(tiny_cache, monkeypatch)


@pytest.fixture
def fresh_recipe(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    """``tiny_recipe`` with a cache of this test's own, empty at its start."""
    return _tiny(tmp_path / "cache", monkeypatch)


def _tiny(cache: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, int]:
    monkeypatch.setenv("NSA_CACHE", str(cache))
    real_corpus, real_train = nsa.corpus.default_corpus, train.train_bank
    trained: dict[str, int] = {"markers": 0, "tracks": 0}

    def corpus(performers: int = 8, takes: int = 8, seed: int = 0, channel: str = "world",
               motion: str = "markers") -> Path:
        return real_corpus(seed=seed, channel=channel, motion=motion, **TINY)

    def counted(dataset: Any, *args: Any, **kwargs: Any) -> Any:
        bank = real_train(dataset, *args, **kwargs)
        trained[preprocessor_kind(bank.preprocessor)] += 1
        return bank

    monkeypatch.setattr(nsa.corpus, "default_corpus", corpus)
    monkeypatch.setattr(train, "train_bank", counted)
    return trained


def test_the_tracks_corpus_holds_the_markers_corpus_audio_byte_for_byte(tiny_recipe: dict[str, int]) -> None:
    markers = nsa.corpus.default_corpus(motion="markers")
    tracks = nsa.corpus.default_corpus(motion="tracks")
    assert markers != tracks and (tracks / "motion").glob("*.csv")
    wavs = sorted(p.name for p in (markers / "audio").glob("*.wav"))
    assert wavs == sorted(p.name for p in (tracks / "audio").glob("*.wav")) and len(wavs) == 4
    for name in wavs:
        assert filecmp.cmp(markers / "audio" / name, tracks / "audio" / name, shallow=False), name


def test_default_tracks_resolves_is_cached_and_reused(fresh_recipe: dict[str, int]) -> None:
    bank = train.resolve_bank("default-tracks")
    assert preprocessor_kind(bank.preprocessor) == "tracks" and set(bank.preprocessor.channels_) <= set(ARKIT_NAMES)
    assert fresh_recipe == {"markers": 0, "tracks": 1}
    again = train.resolve_bank("default-tracks")
    assert fresh_recipe == {"markers": 0, "tracks": 1}  # loaded from the cache, not trained again
    assert sorted(again.entries) == sorted(bank.entries)
    corpus = nsa.corpus.default_corpus(motion="tracks")
    folder = train.default_bank_folder(corpus, motion="tracks")
    assert folder.name.startswith("bank-tracks-person-action-K10-") and (folder / train.BANK_FILE).is_file()
    # the markers default is another bank, in another folder
    assert train.default_bank_folder(nsa.corpus.default_corpus()) != folder


def test_the_tracks_record_adds_its_preprocessor_and_leaves_the_markers_key_as_it_was() -> None:
    markers, tracks = train.training_record(), train.training_record(motion="tracks")
    assert "motion" not in markers  # the markers bank's key is the one already cached everywhere
    assert tracks["motion"] == "tracks"
    assert set(tracks["pca"]) == set(inspect.signature(TracksPreprocessor).parameters)
    assert {k: v for k, v in tracks.items() if k not in ("motion", "pca")} == \
        {k: v for k, v in markers.items() if k != "pca"}
    json.dumps(tracks, allow_nan=False)


def test_default_tracks_trains_on_the_audio_the_default_classifier_was_trained_on(
        tiny_recipe: dict[str, int]) -> None:
    """What the classifier learns from a bank (``train_bank_classifier``): its rate, frame rate,
    front end, actions and training takes' audio (``bank_takes``); equal for the two defaults,
    so the classifier either would train is one and the same."""
    tracks, markers = train.resolve_bank("default-tracks"), train.resolve_bank("default")
    assert (tracks.sr, tracks.fps, tracks.features) == (markers.sr, markers.fps, markers.features)
    assert bank_classifier.bank_actions(tracks) == bank_classifier.bank_actions(markers)
    Xt, yt, gt = bank_classifier.bank_takes(tracks)
    Xm, ym, gm = bank_classifier.bank_takes(markers)
    assert (yt, gt) == (ym, gm) and len(Xt) == 4
    for a, b in zip(Xt, Xm):
        np.testing.assert_array_equal(a, b)


def test_default_tracks_takes_the_markers_default_classifier_and_synthesises_arkit_weights(
        tiny_recipe: dict[str, int], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import nsa.hmm.world_bank as world_bank

    asked: list[Any] = []
    widened: list[Any] = []

    def chosen(bank: Any, *args: Any, **kwargs: Any) -> None:
        asked.append(bank)
        return None  # no classifier: the bank's likelihoods choose (no 6-minute world training here)

    def widen(bank: Any, *args: Any, **kwargs: Any) -> Any:
        widened.append(bank)
        return bank  # the voice world's events are minutes to build in an empty cache (the slow test has them)

    monkeypatch.setattr(bank_classifier, "default_classifier", chosen)
    monkeypatch.setattr(world_bank, "world_adapted", widen)
    take = sorted((nsa.corpus.default_corpus(motion="tracks") / "audio").glob("*_laugh_*.wav"))[0]
    samples, sr = sf.read(take, dtype="float32")
    silence = np.zeros(sr, dtype=np.float32)
    clip = tmp_path / "clip.wav"
    sf.write(clip, np.concatenate([silence, samples, silence]), sr)
    out = tmp_path / "out.csv"
    assert main(["-q", "synth", "default-tracks", str(clip), "-o", str(out), "--live-link"]) == 0
    assert len(asked) == 1 and len(widened) == 1
    assert preprocessor_kind(widened[0].preprocessor) == "tracks"  # the tracks bank is the one widened
    assert preprocessor_kind(asked[0].preprocessor) == "tracks"  # and the one the classifier is asked of
    markers = train.resolve_bank("default")
    assert bank_classifier.classifier_path(asked[0]) == bank_classifier.classifier_path(markers)
    weights = arkit_weights(out)
    assert weights.min() >= 0.0 and weights.max() <= 1.0
    rest = weights[:48]  # the first second is digital silence (0.8 s of it at 60 fps)
    assert np.array_equal(rest, np.zeros_like(rest))
    assert weights.max() > 0.1  # the laugh moves the face


@pytest.mark.slow
def test_nsa_synth_default_tracks_uses_the_cached_default_classifier(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    """The real recipe and the user's cache: the first use trains the tracks bank (1-2 min); the
    classifier it asks for, keyed on its training audio, is the markers default bank's file."""
    from nsa.corpus.make import TakeSpec, generate_take
    from nsa.corpus.performer import sample_performer

    spec = TakeSpec(0, "laugh", 1, 41, 60, 48000, 0.3, 1.5)  # a voice of no default corpus (seed 41)
    audio, _, _ = generate_take(spec, sample_performer(0, 41))
    clip = tmp_path / "laugh.wav"
    sf.write(clip, np.concatenate([np.zeros(48000, np.float32), audio]), 48000)
    out = tmp_path / "out.csv"
    real, asked = bank_classifier.default_classifier, []
    monkeypatch.setattr(bank_classifier, "default_classifier", lambda bank, *a, **k: asked.append(bank) or real(bank, *a, **k))
    assert main(["-q", "synth", "default-tracks", str(clip), "-o", str(out), "--live-link", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    default_file = bank_classifier.classifier_path(train.resolve_bank("default"))
    assert [bank_classifier.classifier_path(b) for b in asked] == [default_file] and default_file.is_file()
    assert [preprocessor_kind(b.preprocessor) for b in asked] == ["tracks"]
    assert any(e["animated"] and e["action"] == "laugh" for e in summary["events"]), summary["events"]
    weights = arkit_weights(out)
    assert 0.0 <= weights.min() <= weights.max() <= 1.0
    assert np.array_equal(weights[:48], np.zeros_like(weights[:48]))
