"""The default classifier's cache key (``nsa.hmm.bank_classifier.classifier_path``, and the prefix
gate's, which holds it) is what the classifier reads from a bank: per entry its name, action,
person, training audio (to 1e-6) and take lengths (``bank_takes``), beside the rate, frame rate, front end,
world and gate settings. The visual side never reaches the classifier, so it is not in the key:
the default blendshape bank (``default-tracks``), trained on the markers default bank's audio,
keys to the markers bank's classifier file and needs no markers bank built to find it.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import soundfile as sf

import nsa.corpus
import nsa.hmm.bank_classifier as bc
import nsa.hmm.train as train
from nsa.cli import main
from nsa.hmm.modelfile import data_sha256
from nsa.prep.tracks import preprocessor_kind
from tests.nsa.hmm.test_default_tracks import _tiny


def _changed(bank: Any, **arrays: np.ndarray) -> Any:
    """A copy of ``bank`` whose first entry's model has ``arrays`` in place of its own."""
    out = copy.deepcopy(bank)
    model = next(iter(out.entries.values())).model
    for name, value in arrays.items():
        setattr(model, name, value)
    return out


def _paths(bank: Any) -> tuple[Path, Path]:
    return bc.classifier_path(bank), bc.prefix_gate_path(bank)


def test_one_frame_of_training_audio_gives_another_classifier(small_bank: Any) -> None:
    m = next(iter(small_bank.entries.values())).model
    A, V, L = np.asarray(m.train_audio_), np.asarray(m.train_visual_), np.asarray(m.lengths_)
    assert len(L) >= 2
    last = int(L[0]) - 1  # the first take's last frame
    shorter = np.array([L[0] - 1, *L[1:]], dtype=L.dtype)
    nudged = A.copy()
    nudged[last, 1] += 1e-3
    split = np.array([L[0] - 1, L[1] + 1, *L[2:]], dtype=L.dtype)  # the same frames, cut one frame earlier
    variants = {
        "as trained": small_bank,
        "one frame dropped": _changed(small_bank, train_audio_=np.delete(A, last, axis=0),
                                      train_visual_=np.delete(V, last, axis=0), lengths_=shorter),
        "one value of one frame": _changed(small_bank, train_audio_=nudged),
        "takes split one frame earlier": _changed(small_bank, lengths_=split),
    }
    paths = {name: _paths(b) for name, b in variants.items()}
    print({name: p[0].name for name, p in paths.items()})
    assert len({p[0] for p in paths.values()}) == len(paths)
    assert len({p[1] for p in paths.values()}) == len(paths)


def test_last_bit_noise_in_the_training_audio_keeps_the_key(small_bank: Any) -> None:
    """The same WAV's features differ in the last bit with BLAS's thread count (1.8e-15 in one energy
    value of the default bank): banks built under 1 and 2 threads share one classifier file."""
    A = np.asarray(next(iter(small_bank.entries.values())).model.train_audio_)
    noisy, zero, below = A.copy(), A.copy(), A.copy()
    noisy[5, 0] += 2e-15 * max(1.0, abs(noisy[5, 0]))
    noisy[7, 3] -= 1e-12
    zero[9, 2] = 0.0
    below[9, 2] = -1e-12  # rounds to -0.0, hashed as 0.0
    paths = {_paths(_changed(small_bank, train_audio_=X)) for X in (A, noisy)}
    assert paths == {_paths(small_bank)}
    assert _paths(_changed(small_bank, train_audio_=zero)) == _paths(_changed(small_bank, train_audio_=below))


def test_the_visual_side_is_not_in_the_key(small_bank: Any) -> None:
    m = next(iter(small_bank.entries.values())).model
    visual = _changed(small_bank, means_=m.means_ + 1.0, covars_=m.covars_ * 2.0,
                      train_visual_=np.asarray(m.train_visual_) + 1.0)
    visual.preprocessor = None  # the bank's motion space: nothing the classifier reads
    assert data_sha256(next(iter(visual.entries.values())).model) != data_sha256(m)  # what the key hashed before
    assert _paths(visual) == _paths(small_bank)


def test_default_tracks_finds_its_classifier_without_building_the_markers_bank(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A fresh cache, ``nsa synth default-tracks``: the tracks corpus and bank are built, the
    default classifier is asked of the tracks bank, and no markers corpus or bank is made; the
    classifier and prefix gate files it keys to are the markers default bank's (one recipe, one audio)."""
    import nsa.hmm.world_bank as world_bank

    trained = _tiny(tmp_path / "cache", monkeypatch)
    corpora: list[str] = []
    tiny_corpus = nsa.corpus.default_corpus

    def corpus(*args: Any, motion: str = "markers", **kwargs: Any) -> Path:
        corpora.append(motion)
        return tiny_corpus(*args, motion=motion, **kwargs)

    asked: list[Any] = []
    monkeypatch.setattr(nsa.corpus, "default_corpus", corpus)
    # the classifier's key is taken (classifier_path), its 6-minute world training is not: the bank's likelihoods choose
    monkeypatch.setattr(bc, "train_bank_classifier", lambda bank, *a, **k: asked.append(bank))
    monkeypatch.setattr(world_bank, "world_adapted", lambda bank, *a, **k: bank)
    clip = tmp_path / "clip.wav"
    rng = np.random.default_rng(0)
    print("[seed] clip noise: 0")
    sf.write(clip, np.concatenate([np.zeros(48000), 0.3 * rng.standard_normal(48000), np.zeros(24000)]), 48000)
    assert main(["-q", "synth", "default-tracks", str(clip), "-o", str(tmp_path / "out.csv"), "--live-link"]) == 0
    assert trained == {"markers": 0, "tracks": 1} and corpora and set(corpora) == {"tracks"}
    assert [preprocessor_kind(b.preprocessor) for b in asked] == ["tracks"]
    assert not any(p.name.startswith("bank-person-action") for p in (tmp_path / "cache").iterdir())
    markers = train.resolve_bank("default")
    assert preprocessor_kind(markers.preprocessor) == "markers" and list(markers.entries) == list(asked[0].entries)
    assert _paths(asked[0]) == _paths(markers)
