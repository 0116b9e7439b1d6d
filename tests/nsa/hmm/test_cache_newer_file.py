"""A cache entry a newer nsa made (a later format, a front end this nsa does not know) is kept:
this nsa builds and then reads its own copy beside it (``nsa.paths.own_copy``), instead of building
over it and leaving the newer nsa an older file to rebuild in turn (session 28's Left list). A
damaged or an older file is still built over in place."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from nsa import __version__
from nsa.errors import ModelFileError, NewerFileError
from nsa.io.arrayfile import META_KEY, save_arrays
from nsa.paths import load_cached, own_copy


def _newer(src: Path, dst: Path, **edit) -> Path:
    """``src`` as a newer nsa would have written it: ``edit`` applied to its record, re-signed."""
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != META_KEY}
        record = json.loads(bytes(z[META_KEY]).decode())
    kind, version = record.pop("format"), record.pop("format_version")
    record.pop("arrays"), record.pop("digest")
    version = edit.pop("format_version", version)
    record.update(edit)
    return save_arrays(dst, kind, version, arrays, record, compress=False)


def test_own_copy_is_named_by_this_version_beside_the_file(tmp_path) -> None:
    assert own_copy(tmp_path / "bank-classifier-0123456789abcdef.npz") == \
        tmp_path / f"bank-classifier-0123456789abcdef.nsa-{__version__}.npz"


def test_load_cached_keeps_a_newer_file_and_uses_its_own_copy(tmp_path) -> None:
    path = tmp_path / "thing.npz"
    path.write_bytes(b"newer")

    def load(p: Path) -> str:
        if p.read_bytes() == b"newer":
            raise NewerFileError("made by a newer nsa", path=p)
        if p.read_bytes() == b"broken":
            raise ModelFileError("truncated", path=p)
        return p.read_bytes().decode()

    got, where = load_cached(path, load, "thing")
    assert got is None and where == own_copy(path)  # build it, beside
    where.write_bytes(b"ours")
    assert load_cached(path, load, "thing") == ("ours", where)
    where.write_bytes(b"broken")  # our own copy damaged: rebuilt there, the newer file still kept
    assert load_cached(path, load, "thing") == (None, where)
    assert path.read_bytes() == b"newer"
    path.write_bytes(b"broken")  # a damaged file (not a newer nsa's): built over in place
    assert load_cached(path, load, "thing") == (None, path)
    path.unlink()
    assert load_cached(path, load, "thing") == (None, path)


@pytest.mark.parametrize("newer", ["format", "front end", "front-end option"])
def test_a_cached_classifier_of_a_newer_nsa_is_kept(newer, tmp_path, caplog) -> None:
    """The default classifier's cache (``_cached``): trained once beside the newer file, then read
    from there; the newer nsa's file is byte for byte what it wrote."""
    from nsa.classify import ActionClassifier
    from nsa.hmm.bank_classifier import _cached

    caplog.set_level(logging.INFO, logger="nsa.paths")
    rng = np.random.default_rng(3)
    X = [rng.normal(size=(40, 13)) + 3 * (i % 2) for i in range(8)]
    clf = ActionClassifier(calibrate=False, max_false_reject=0.0).fit(X, ["laugh", "cry"] * 4)
    mine = clf.save(tmp_path / "src.npz")
    record = json.loads(bytes(np.load(mine)[META_KEY]).decode())
    edit = {"format": {"format_version": 99},
            "front end": {"features": {**record["features"], "front_end": 3}},
            "front-end option": {"features": {**record["features"], "floors": "relative-gated-v9"}}}[newer]
    path = _newer(mine, tmp_path / "bank-classifier-0123456789abcdef.npz", **edit)
    before = path.read_bytes()
    trained = []

    def train() -> ActionClassifier:
        trained.append(1)
        return clf

    for _ in range(2):
        got = _cached(path, ActionClassifier.load, train, "classifier", "training the classifier")
        assert got is not None and list(got.classes_) == list(clf.classes_)
    assert trained == [1], "trained again: the own copy was not read"
    assert path.read_bytes() == before, "the newer nsa's file was built over"
    assert own_copy(path).is_file()
    assert "made by a newer nsa" in caplog.text


def test_cached_clips_of_a_newer_format_are_kept(tmp_path, monkeypatch) -> None:
    """The featurised clip caches (``_cached_clips``): a file of a later format_version."""
    from nsa.features import MfccConfig
    from nsa.hmm import bank_classifier as bc

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    features = MfccConfig()
    built = []

    def build():
        built.append(1)
        return [np.ones((5, 13)), np.zeros((4, 13))], ["laugh", "cry"], ["a", "b"]

    X, y, g = bc._cached_clips("voice-world", "tag ", features, build)
    path = bc.clips_path("voice-world", "tag ", features)
    assert path.is_file() and built == [1]
    newer = _newer(path, tmp_path / "newer.npz", format_version=7)
    newer.replace(path)
    before = path.read_bytes()
    for _ in range(2):
        X2, y2, g2 = bc._cached_clips("voice-world", "tag ", features, build)
        assert y2 == y and g2 == g and all(np.array_equal(a, b) for a, b in zip(X, X2))
    assert built == [1, 1] and path.read_bytes() == before and own_copy(path).is_file()


def test_a_damaged_cache_file_is_still_rebuilt_in_place(tmp_path, monkeypatch) -> None:
    from nsa.features import MfccConfig
    from nsa.hmm import bank_classifier as bc

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    path = bc.clips_path("voice-world", "tag ", MfccConfig())
    path.write_bytes(b"not a zip")
    bc._cached_clips("voice-world", "tag ", MfccConfig(), lambda: ([np.ones((3, 13))], ["laugh"], ["a"]))
    assert not own_copy(path).exists()
    with pytest.raises(ModelFileError, match="expected"):  # a real file now: another kind is refused
        from nsa.io.arrayfile import load_arrays
        load_arrays(path, "nsa-bank", 2)


def test_nsa_cache_list_and_prune_know_the_own_copies(tmp_path) -> None:
    """`nsa cache list` judges this nsa's own copy as the entry it stands beside (kept while a
    default uses that name), and another nsa version's own copy as unused (prune may remove it)."""
    from nsa.app.cache import DEFAULT, UNUSED, DefaultUses, prune, scan

    used = "bank-classifier-0123456789abcdef.npz"
    names = [used, f"bank-classifier-0123456789abcdef.nsa-{__version__}.npz",
             "bank-classifier-0123456789abcdef.nsa-0.28.0.npz", f"retarget_00000000deadbeef.nsa-{__version__}.npz"]
    for n in names:
        (tmp_path / n).write_bytes(b"x" * 64)
    entries = {e.name: e for e in scan(tmp_path, DefaultUses(names={used: "the default classifier"}))}
    assert {entries[n].kind for n in names} == {"classifier", "retarget"}
    assert entries[names[1]].status == DEFAULT and "own copy" in entries[names[1]].why
    assert entries[names[2]].status == UNUSED and "0.28.0's own copy" in entries[names[2]].why
    assert entries[names[3]].status == UNUSED
    prune(tmp_path, entries.values())
    assert (tmp_path / used).is_file() and (tmp_path / names[1]).is_file()
    assert not (tmp_path / names[2]).exists() and not (tmp_path / names[3]).exists()


def test_nsa_cache_list_reads_this_nsas_own_copy_of_a_newer_default_bank(small_bank, tmp_path, monkeypatch) -> None:
    """`nsa cache list` opens the default bank to name what derives from it: a newer nsa's bank
    there was an error ("made by a newer nsa") that stopped list and prune; now this nsa's own
    copy beside it is read, and without one what derives from a bank cannot be judged (kept)."""
    from nsa.app.cache import default_uses
    from nsa.corpus.default import default_corpus_path
    from nsa.hmm.bank_classifier import classifier_path
    from nsa.hmm.train import BANK_FILE, default_bank_folder

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    corpus = default_corpus_path()
    corpus.mkdir(parents=True)
    (corpus / "manifest.csv").write_text("take\n")
    (corpus / "corpus.json").write_text("{}")
    folder = default_bank_folder(corpus)
    folder.mkdir(parents=True)
    mine = small_bank.save(tmp_path / "mine.npz")
    _newer(mine, folder / BANK_FILE, format_version=99)
    uses = default_uses()
    assert uses.derived_unknown and "newer nsa" in uses.derived_unknown
    mine.replace(own_copy(folder / BANK_FILE))
    uses = default_uses()
    assert uses.derived_unknown is None and classifier_path(small_bank).name in uses.names
    assert "own copy" in uses.names[folder.name]
