"""`nsa cache list|prune` (nsa.app.cache): what the cache holds, and removing only what this nsa's
defaults cannot use: never a default (proved by serving the defaults from the pruned cache with
every builder replaced by a failure), nothing while a build holds a lock, never half an entry."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import nsa.app.cache as cache_mod
from nsa.app.cache import DEBRIS, DEFAULT, UNKNOWN, UNUSED, default_uses, prune, scan
from nsa.cli import main
from nsa.paths import build_lock, cache_dir

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="flock: POSIX only (no lock on Windows)")

# Names of entries an older nsa (or another config) left: nsa's own name patterns, keys no default of
# this nsa computes.
STALE = {"corpus-v1-p8-t8-s0": "corpus", "bank-person-action-K10-0123456789ab": "bank",
         "bank-classifier-00000000deadbeef.npz": "classifier", "bank-world-00000000deadbeef.npz": "world-bank",
         "voice-world-00000000deadbeef.npz": "clips", "retarget_00000000deadbeef.npz": "retarget"}


def _fake_entry(root: Path, name: str) -> None:
    """A stand-in for a cached entry: a folder with files (corpus, bank) or a file; prune decides by
    name and status, never by content."""
    path = root / name
    if name.endswith(".npz"):
        path.write_bytes(os.urandom(2048))
    else:
        (path / "audio").mkdir(parents=True)
        for i in range(5):
            (path / "audio" / f"take{i}.wav").write_bytes(os.urandom(1024))
        (path / "manifest.csv").write_text("take\n")
    (root / f".{name}.lock").write_text("1")


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _cli_json(argv: list[str], capsys) -> tuple[int, dict]:
    capsys.readouterr()
    rc = main(argv)
    out = capsys.readouterr().out
    return rc, (json.loads(out) if out.strip() else {})


def test_stale_entries_debris_and_strangers_are_judged_by_name(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    for name in STALE:
        _fake_entry(tmp_path, name)
    (tmp_path / "my-notes.txt").write_text("a user's file")  # not a name nsa makes
    dead, alive = _dead_pid(), os.getppid()
    (tmp_path / f".corpus-v4-p8-t8-s0.building-{dead}-1").mkdir()
    (tmp_path / f".corpus-v4-p8-t8-s0.building-{alive}-1").mkdir()
    (tmp_path / ".bank-classifier-00000000cafef00d.npz.lock").write_text("1")  # its entry is gone
    entries = {e.name: e for e in scan(tmp_path, default_uses())}
    for name, kind in STALE.items():
        assert entries[name].kind == kind
    # the default bank is not built here: what derives from a bank cannot be judged, so it stays
    assert entries["bank-classifier-00000000deadbeef.npz"].status == UNKNOWN
    assert entries["bank-world-00000000deadbeef.npz"].status == UNKNOWN
    assert entries["voice-world-00000000deadbeef.npz"].status == DEFAULT  # a default's build would read clips
    for name in ("corpus-v1-p8-t8-s0", "bank-person-action-K10-0123456789ab", "retarget_00000000deadbeef.npz",
                 ".bank-classifier-00000000cafef00d.npz.lock"):
        assert entries[name].status == UNUSED, name
    assert entries["my-notes.txt"].status == UNKNOWN
    assert entries[f".corpus-v4-p8-t8-s0.building-{dead}-1"].status == DEBRIS
    assert entries[f".corpus-v4-p8-t8-s0.building-{alive}-1"].status == UNKNOWN  # a build under way
    assert entries["corpus-v1-p8-t8-s0"].bytes == 5 * 1024 + len("take\n")
    done = prune(tmp_path, entries.values())
    removed = {d.entry.name for d in done if d.removed}
    assert removed == {"corpus-v1-p8-t8-s0", "bank-person-action-K10-0123456789ab", "retarget_00000000deadbeef.npz",
                       ".bank-classifier-00000000cafef00d.npz.lock", f".corpus-v4-p8-t8-s0.building-{dead}-1"}
    left = set(os.listdir(tmp_path))
    assert not removed & left
    assert ".corpus-v1-p8-t8-s0.lock" not in left  # the lock goes with its entry
    assert {"my-notes.txt", "bank-classifier-00000000deadbeef.npz", f".corpus-v4-p8-t8-s0.building-{alive}-1"} <= left


def test_nothing_is_removed_while_a_build_holds_a_lock(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    for name in STALE:
        _fake_entry(tmp_path, name)
    before = sorted(os.listdir(tmp_path))
    # any build: a classifier's build reads clip files it holds no lock on
    with build_lock(tmp_path / "bank-classifier-0123456789abcdef.npz"):
        rc, doc = _cli_json(["cache", "prune", "--dry-run", "--json"], capsys)
        assert rc == 0 and doc["dry_run"] and not doc["removed"]
        assert {s["reason"] for s in doc["skipped"]} == {
            f"a build is under way (bank-classifier-0123456789abcdef.npz, pid {os.getpid()})"}
        assert doc["builds_under_way"] == [{"name": "bank-classifier-0123456789abcdef.npz", "pid": str(os.getpid())}]
        rc = main(["cache", "prune"])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc != 0
        assert len(err) == 1 and "a build is under way" in err[0] and "nothing removed" in err[0]
        assert sorted(os.listdir(tmp_path)) == sorted(before + [".bank-classifier-0123456789abcdef.npz.lock"])
    rc, doc = _cli_json(["cache", "prune", "--json"], capsys)
    assert rc == 0 and {"corpus-v1-p8-t8-s0", "bank-person-action-K10-0123456789ab"} <= {
        r["name"] for r in doc["removed"]}
    assert not (tmp_path / "corpus-v1-p8-t8-s0").exists()


def test_an_interrupted_prune_leaves_no_half_entry_and_the_next_one_finishes(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    _fake_entry(tmp_path, "corpus-v1-p8-t8-s0")
    real_rmtree = cache_mod.shutil.rmtree

    def dies_midway(path, *a, **k):  # deletes one take, then the process is "killed"
        next(Path(path).rglob("*.wav")).unlink()
        raise KeyboardInterrupt

    monkeypatch.setattr(cache_mod.shutil, "rmtree", dies_midway)
    with pytest.raises(KeyboardInterrupt):
        prune(tmp_path, scan(tmp_path, default_uses()))
    # no reader finds a corpus with a take missing under the corpus's name (default_corpus trusts a
    # folder that has its manifest)
    assert not (tmp_path / "corpus-v1-p8-t8-s0").exists()
    debris = [n for n in os.listdir(tmp_path) if ".pruning-" in n]
    assert debris == [f".corpus-v1-p8-t8-s0.pruning-{os.getpid()}"]
    monkeypatch.setattr(cache_mod.shutil, "rmtree", real_rmtree)
    entries = scan(tmp_path, default_uses())
    assert [e.status for e in entries if e.name == debris[0]] == [DEBRIS]
    prune(tmp_path, entries)
    assert not [n for n in os.listdir(tmp_path) if "corpus-v1" in n]


def test_the_json_documents_are_the_documented_ones(tmp_path, monkeypatch, capsys) -> None:
    from tests.nsa.live.test_json_docs import _check, _section

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    for name in STALE:
        _fake_entry(tmp_path, name)
    rc, doc = _cli_json(["cache", "list", "--json"], capsys)
    assert rc == 0
    _check(doc, _section("`nsa cache list"), "nsa cache list")
    for e in doc["entries"]:
        _check(e, _section("Cache entries"), "nsa cache list entry")
    assert doc["prunable_bytes"] == sum(e["bytes"] for e in doc["entries"] if e["status"] in (UNUSED, DEBRIS))
    rc, doc = _cli_json(["cache", "prune", "--dry-run", "--json"], capsys)
    assert rc == 0
    _check(doc, _section("`nsa cache prune"), "nsa cache prune")
    assert doc["removed"] and all(set(r) == {"name", "kind", "bytes"} for r in doc["removed"])
    assert (tmp_path / "corpus-v1-p8-t8-s0").is_dir()  # a dry run removes nothing
    assert main(["cache", "list", "--model", "default-tracks"]) == 0  # a default's name is no file to load


def _link_tree(src: Path, dst: Path) -> None:
    """``src``'s visible entries hard-linked into ``dst`` (same file system: no copy; prune only
    renames and unlinks names, so the originals are never touched)."""
    for entry in src.iterdir():
        if entry.name.startswith(".") or "-tracks" in entry.name:  # the blendshape default: not this test's
            continue
        if entry.is_dir():
            for f in entry.rglob("*"):
                if f.is_file():
                    (dst / f.relative_to(src)).parent.mkdir(parents=True, exist_ok=True)
                    os.link(f, dst / f.relative_to(src))
        else:
            os.link(entry, dst / entry.name)


def _never(what: str):
    def built(*a, **k):
        raise AssertionError(f"the pruned cache had to build {what} again")
    return built


def test_prune_keeps_every_default_replay_opens(tmp_path, monkeypatch, capsys) -> None:
    """The defaults are built (or found) in the user cache, the whole cache is linked into a fresh one
    with stale entries beside it, pruned there, and a default replay's models (corpus, bank, classifier,
    world-adapted bank, the rig's retarget) are then served from it with every builder failing."""
    pytest.importorskip("mujoco")
    import nsa.corpus.make
    import nsa.hmm.adapt
    import nsa.hmm.bank_classifier as bank_classifier
    import nsa.hmm.train as train
    import sim.rig
    from nsa.app.synthesize import bank_and_classifier
    from nsa.hmm.train import resolve_bank

    bank, classifier = bank_and_classifier(resolve_bank(None), default="default")  # built once, then cached
    retarget = sim.rig.default_retarget()
    user_cache = cache_dir()
    try:
        os.link(next(p for p in user_cache.iterdir() if p.is_file()), tmp_path / ".probe")
        (tmp_path / ".probe").unlink()
    except (OSError, StopIteration):
        pytest.skip("the user cache and tmp are on different file systems (no hard links)")
    _link_tree(user_cache, tmp_path)
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    for name in STALE:
        _fake_entry(tmp_path, name)
    rc, doc = _cli_json(["cache", "list", "--json"], capsys)
    assert rc == 0
    status = {e["name"]: e["status"] for e in doc["entries"]}
    assert all(status[n] == UNUSED for n in ("corpus-v1-p8-t8-s0", "bank-person-action-K10-0123456789ab",
                                              "bank-classifier-00000000deadbeef.npz", "retarget_00000000deadbeef.npz"))
    rc, doc = _cli_json(["cache", "prune", "--json"], capsys)
    assert rc == 0 and not doc["skipped"]
    assert set(STALE) - {"voice-world-00000000deadbeef.npz"} <= {r["name"] for r in doc["removed"]}
    print(f"pruned {len(doc['removed'])} entries, {doc['freed_bytes'] / 1e6:.0f} MB; kept {doc['kept']}")

    monkeypatch.setattr(nsa.corpus.make, "make_corpus", _never("the corpus"))
    monkeypatch.setattr(train, "train_bank", _never("the default bank"))
    monkeypatch.setattr(bank_classifier, "train_bank_classifier", _never("the default classifier"))
    monkeypatch.setattr(bank_classifier, "world_clips", _never("the voice world's clips"))
    monkeypatch.setattr(nsa.hmm.adapt, "adapt_bank_features", _never("the world-adapted bank"))
    monkeypatch.setattr(sim.rig, "fit_retarget", _never("the retarget fit"))
    bank2, classifier2 = bank_and_classifier(resolve_bank(None), default="default")
    retarget2 = sim.rig.default_retarget()
    assert bank2.names == bank.names
    np.testing.assert_array_equal(bank2.model(bank.names[0]).audio_means_, bank.model(bank.names[0]).audio_means_)
    assert classifier2.classes_ == classifier.classes_
    assert retarget2.servo_names_ == retarget.servo_names_
    # and pruning again finds nothing more to remove: what is left is what the defaults use
    rc, doc = _cli_json(["cache", "prune", "--dry-run", "--json"], capsys)
    assert rc == 0 and not doc["removed"]
