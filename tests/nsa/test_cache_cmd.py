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
         "voice-world-00000000deadbeef.npz": "clips", "retarget_00000000deadbeef.npz": "retarget",
         "background-gate-00000000deadbeef.npz": "background-gate"}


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
    assert entries["background-gate-00000000deadbeef.npz"].status == UNKNOWN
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
    assert {"my-notes.txt", "bank-classifier-00000000deadbeef.npz", "background-gate-00000000deadbeef.npz",
            f".corpus-v4-p8-t8-s0.building-{alive}-1"} <= left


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


# -- every kind of entry nsa writes, listed with its size and what it is for ---------------------

PRODUCT = [Path(cache_mod.__file__).resolve().parents[2] / d for d in ("nsa", "sim", "robot")]
# Where the cache folder itself is read, not named into: the listing (cmd_cache) and cache_dir's own module.
READERS = {("nsa/cli.py", "cmd_cache"), ("nsa/paths.py", "cache_dir")}
# Where the name comes from the callers: clips_path(NAME, ...) writes NAME-<hash>.npz, _cached_clips passes it on.
NAMED_BY_CALLERS = {("nsa/hmm/bank_classifier.py", "clips_path"): ("clips_path", "_cached_clips")}
CLIP_MAKERS = {"clips_path", "_cached_clips"}


def _written_prefixes() -> tuple[set[str], list[str]]:
    """The literal start of every name the product code puts in the cache: ``cache_dir() / f"NAME-{...}"``
    and ``_cached_clips("NAME", ...)`` (which writes ``clips_path``'s NAME-<hash>.npz); and every other
    use of ``cache_dir()`` (a name made some way this scan cannot read), as ``file:function``."""
    import ast

    root = PRODUCT[0].parent
    prefixes: set[str] = set()
    unread: list[str] = []

    def lead(node: ast.expr) -> str | None:
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            return node.value
        if isinstance(node, ast.JoinedStr) and node.values and isinstance(node.values[0], ast.Constant):
            return str(node.values[0].value)
        return None

    def is_call(node: ast.AST, name: str) -> bool:
        return isinstance(node, ast.Call) and (getattr(node.func, "id", None) == name
                                               or getattr(node.func, "attr", None) == name)

    for top in PRODUCT:
        for file in sorted(top.rglob("*.py")):
            rel = file.relative_to(root).as_posix()
            text = file.read_text()
            if "cache_dir" not in text and not any(m in text for m in CLIP_MAKERS):
                continue
            tree = ast.parse(text, rel)
            named: set[int] = set()
            seen: set[int] = set()
            for fn in [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]:
                for node in ast.walk(fn):
                    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div) and is_call(node.left, "cache_dir"):
                        text = lead(node.right)
                        if (rel, fn.name) in NAMED_BY_CALLERS:
                            pass
                        elif text is None:
                            unread.append(f"{rel}:{fn.name}")
                        else:
                            prefixes.add(text)
                        named.add(id(node.left))
                    elif any(is_call(node, m) for m in CLIP_MAKERS) and fn.name not in CLIP_MAKERS:
                        text = lead(node.args[0]) if node.args else None  # type: ignore[attr-defined]
                        if text is None or isinstance(node.args[0], ast.JoinedStr):  # type: ignore[attr-defined]
                            unread.append(f"{rel}:{fn.name}")
                        else:
                            prefixes.add(f"{text}-")
                for node in ast.walk(fn):
                    if is_call(node, "cache_dir"):
                        seen.add(id(node))
                        if id(node) not in named and (rel, fn.name) not in READERS:
                            unread.append(f"{rel}:{fn.name}")
            unread += [f"{rel}:<module>" for n in ast.walk(tree) if is_call(n, "cache_dir") and id(n) not in seen]
    return prefixes, sorted(set(unread))


def test_every_name_nsa_writes_into_the_cache_is_a_kind_the_listing_knows() -> None:
    """A new cache file nsa writes (a builder's ``cache_dir() / f"..."``, a new ``_cached_clips``
    name) fails here until nsa/app/cache.py's ``_KINDS`` says what it is; a kind no code writes
    any more fails too (dead)."""
    import re

    written, unread = _written_prefixes()
    assert not unread, f"cache_dir() used where this test cannot read the name written: {unread}"
    known = {re.match(r"[\w-]*", pattern.pattern)[0] for pattern, _, _ in cache_mod._KINDS}  # type: ignore[index]
    assert written - known == set(), "names nsa writes that `nsa cache` does not know"
    assert known - written == set(), "kinds `nsa cache` knows that no code writes"
    # the scan reads what it should: the builders known before this test
    assert {"bank-classifier-", "background-gate-", "background-gate-features-", "backgrounds-",
            "background-mixed-targets-", "retarget_", "corpus-v", "voice-world-"} <= written


@pytest.fixture(scope="module")
def tiny_bank(small_dataset, tmp_path_factory):
    """A 2-state, 2-iteration bank of the foundation corpus, saved (only the names it keys are read)."""
    from nsa.hmm.train import train_bank

    bank = train_bank(small_dataset, mode="action", n_states=2, seed=0, n_jobs=1,
                      params={"n_restarts": 1, "n_iter": 2})
    folder = tmp_path_factory.mktemp("tiny-bank") / "bank"
    bank.save(folder)
    return bank, folder


def _one_name_of_each_kind(bank, corpus: Path) -> dict[str, str]:
    """name -> kind of one entry of every kind nsa writes, each named by the product's own path
    function (with NSA_CACHE set, in the test's cache); the clip caches by every name the source
    scan finds."""
    from nsa.background_gate import BackgroundGate
    from nsa.corpus.default import default_corpus_path
    from nsa.hmm import bank_classifier as bc
    from nsa.hmm.train import default_bank_folder
    from nsa.hmm.world_bank import world_bank_path

    try:
        from sim.rig import default_retarget_path

        retarget = default_retarget_path()
    except ImportError:  # no MuJoCo: the name's shape from the regex's own example
        retarget = cache_dir() / "retarget_0123456789abcdef.npz"
    named = {"corpus-v": ("corpus", default_corpus_path()), "bank-": ("bank", default_bank_folder(corpus)),
             "bank-classifier-": ("classifier", bc.classifier_path(bank)),
             "bank-world-": ("world-bank", world_bank_path(bank)),
             "speech-prefix-gate-": ("prefix-gate", bc.prefix_gate_path(bank)),
             "background-gate-": ("background-gate", bc.background_gate_path(bank)),
             "background-gate-features-": ("gate-features",
                                           bc.gate_features_path(BackgroundGate(bank.fps), bank.features)),
             "retarget_": ("retarget", retarget)}
    written, _ = _written_prefixes()
    for prefix in written - set(named):  # _cached_clips's names
        named[prefix] = ("clips", bc.clips_path(prefix[:-1], "a tag", bank.features))
    assert all(path.parent == cache_dir() for _, path in named.values())
    return {path.name: kind for kind, path in named.values()}


def test_every_kind_is_listed_with_its_size_and_what_it_is_for(tmp_path, monkeypatch, capsys, tiny_bank,
                                                                 small_corpus) -> None:
    """One entry of each kind nsa writes, named by the product's path functions, plus a stranger (a
    visible and a hidden name nsa does not make), a lock whose entry is gone and a dead build's debris:
    `nsa cache list` shows every one with its kind, exact size and what it is for; prune removes no
    stranger and, while a background gate builds, nothing at all."""
    from nsa.hmm.bank_classifier import background_gate_path

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    bank, _ = tiny_bank
    kinds = _one_name_of_each_kind(bank, small_corpus)
    assert set(kinds.values()) == {k for _, k, _ in cache_mod._KINDS}
    for name in kinds:
        _fake_entry(tmp_path, name)
    strangers = {"my-notes.txt": "a user's file", ".my-hidden-notes": "a user's hidden file"}
    for name, text in strangers.items():
        (tmp_path / name).write_text(text)
    (tmp_path / ".bank-classifier-00000000cafef00d.npz.lock").write_text("1")
    debris = f".corpus-v4-p8-t8-s0.building-{_dead_pid()}-1"
    (tmp_path / debris).mkdir()
    expected = {**kinds, **dict.fromkeys(strangers, "unknown"), ".bank-classifier-00000000cafef00d.npz.lock": "lock",
                debris: "debris"}

    rc, doc = _cli_json(["cache", "list", "--json"], capsys)
    assert rc == 0
    listed = {e["name"]: e for e in doc["entries"]}
    assert {n: e["kind"] for n, e in listed.items()} == expected  # every entry, none hidden, each of its kind
    for name, e in listed.items():
        path = tmp_path / name
        size = sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() else path.stat().st_size
        assert e["bytes"] == size, name
        assert e["what"] == cache_mod.what_of(name, e["kind"])
    whats = {n: listed[n]["what"] for n in kinds}
    assert "not a name nsa makes" not in whats.values()
    assert len(set(whats.values())) == len(kinds)  # each kind (and each clip cache) says what it is for
    assert "background gate" in whats[background_gate_path(bank).name]
    assert {listed[n]["status"] for n in strangers} == {UNKNOWN}
    assert {listed[n]["what"] for n in strangers} == {"not a name nsa makes"}
    rc = main(["cache", "list"])
    lines = capsys.readouterr().out.splitlines()
    for name, e in listed.items():  # the text: one line per entry with its size and what it is for
        line = next(line for line in lines if f"  {name}: " in line)
        assert f"{e['bytes'] / 1e6:.1f} MB" in line and e["what"] in line and e["kind"] in line

    with build_lock(background_gate_path(bank)):  # a gate build under way: nothing goes
        rc, doc = _cli_json(["cache", "prune", "--json"], capsys)
    assert rc != 0 and set(os.listdir(tmp_path)) == {*expected, *(f".{n}.lock" for n in kinds)}
    rc, doc = _cli_json(["cache", "prune", "--json"], capsys)
    assert rc == 0 and debris in {r["name"] for r in doc["removed"]}
    assert all((tmp_path / n).read_text() == text for n, text in strangers.items())  # never a stranger


def test_the_background_gate_entries_are_a_default_only_where_the_gate_is_on(tmp_path, monkeypatch, capsys,
                                                                             tiny_bank, small_corpus) -> None:
    """With config/live.toml's `[select] background_gate` on, a bank's gate is what replay opens and its
    clips and shared features what the gate's build reads while the gate is missing; with it off,
    prune may remove all of them; the classifier's clips are judged as before either way."""
    from dataclasses import replace

    import nsa.hmm.train as train
    from nsa.hmm.bank_classifier import background_gate_path, classifier_path
    from nsa.live.config import LiveConfig

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    monkeypatch.setattr(train, "DEFAULT_MODELS", {})  # no default bank here: only --model BANK is judged
    bank, folder = tiny_bank
    kinds = _one_name_of_each_kind(bank, small_corpus)
    for name, kind in kinds.items():
        if kind in ("background-gate", "gate-features", "clips", "classifier"):
            _fake_entry(tmp_path, name)
    gate = background_gate_path(bank).name
    gate_inputs = {n for n in kinds if n.startswith(("backgrounds-", "background-mixed-targets-",
                                                     "background-gate-features-"))}
    assert len(gate_inputs) == 3
    shipped = LiveConfig.load(None)

    def listed(gate_on: bool) -> dict[str, dict]:
        monkeypatch.setattr(LiveConfig, "load", classmethod(lambda cls, path: replace(shipped, background_gate=gate_on)))
        rc, doc = _cli_json(["cache", "list", "--model", str(folder), "--json"], capsys)
        assert rc == 0
        return {e["name"]: e for e in doc["entries"]}

    on = listed(True)
    assert on[gate]["status"] == DEFAULT and on[gate]["why"] == f"{folder}'s background gate"
    assert on[classifier_path(bank).name]["status"] == DEFAULT
    assert {on[n]["status"] for n in kinds if kinds[n] == "clips"} == {UNUSED}  # all built: no build reads them
    (tmp_path / classifier_path(bank).name).unlink()
    (tmp_path / gate).unlink()
    on = listed(True)
    assert {on[n]["status"] for n in gate_inputs} == {DEFAULT}  # the gate is missing: its build reads them
    assert all("background gate's build" in on[n]["why"] for n in gate_inputs)
    off = listed(False)
    assert {off[n]["status"] for n in gate_inputs} == {UNUSED}  # no default gate: nothing reads them
    assert {off[n]["status"] for n in kinds if kinds[n] == "clips" and n not in gate_inputs} == {DEFAULT}
    _fake_entry(tmp_path, gate)
    assert listed(False)[gate]["status"] == UNUSED and listed(True)[gate]["status"] == DEFAULT


def test_the_live_settings_a_user_replays_with_decide_which_gates_are_defaults(tmp_path, monkeypatch, capsys,
                                                                                 tiny_bank, small_corpus) -> None:
    """A user who turns the background gate on in their own live settings (`nsa replay --config
    my.toml`) gives `nsa cache` the same file: their gate is then a default, not prunable; with a copy
    that turns it off it is unused, whatever config/live.toml ships."""
    import re

    import nsa.hmm.train as train
    from nsa.hmm.bank_classifier import background_gate_path
    from nsa.paths import CONFIG_DIR

    cache = tmp_path / "cache"
    cache.mkdir()
    monkeypatch.setenv("NSA_CACHE", str(cache))
    monkeypatch.setattr(train, "DEFAULT_MODELS", {})  # only --model BANK is judged
    bank, folder = tiny_bank
    gate = background_gate_path(bank).name
    _fake_entry(cache, gate)
    shipped = (CONFIG_DIR / "live.toml").read_text()
    status = {}
    for on in (True, False):
        mine = tmp_path / f"my_{on}.toml"
        text, n = re.subn(r"(?m)^background_gate = (true|false)", f"background_gate = {str(on).lower()}", shipped)
        assert n == 1
        mine.write_text(text)
        rc, doc = _cli_json(["cache", "list", "--model", str(folder), "--config", str(mine), "--json"], capsys)
        assert rc == 0
        status[on] = {e["name"]: e["status"] for e in doc["entries"]}[gate]
    assert status == {True: DEFAULT, False: UNUSED}
    rc, doc = _cli_json(["cache", "prune", "--dry-run", "--model", str(folder), "--config", str(tmp_path / "my_True.toml"),
                         "--json"], capsys)
    assert rc == 0 and gate not in {r["name"] for r in doc["removed"]}
