"""Two nsa processes on a cold cache build each default once: the second waits and says so.

nsa.paths.build_lock (an flock beside the cached file): before it, two `nsa replay` started at once
both built the default corpus and both trained the default bank (atomic writes kept the files
whole, but the work was done twice). The builders are replaced by cheap fakes so these are fast.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import nsa.hmm.bank_classifier as bank_classifier
import nsa.hmm.train as train
from nsa.corpus.versions import GENERATOR_VERSION
from nsa.paths import build_lock

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="flock: POSIX only (no lock on Windows)")

CORPUS_IN_CHILD = """
import logging, sys
import nsa.corpus.make
logging.basicConfig(level=logging.INFO, format="%(message)s")
def built_here(*a, **k):
    raise SystemExit("the waiting process built the corpus itself")
nsa.corpus.make.make_corpus = built_here
from nsa.corpus import default_corpus
print(default_corpus(performers=2, takes=2))
"""


def _wait_for(predicate, timeout: float = 30.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_a_second_process_waits_for_the_corpus_the_first_is_building(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    corpus = cache / f"corpus-v{GENERATOR_VERSION}-p2-t2-s0"
    err = tmp_path / "child.err"
    with build_lock(corpus):  # this process is "the first one", mid-build
        with open(err, "w") as stderr:
            child = subprocess.Popen([sys.executable, "-c", CORPUS_IN_CHILD], env={**os.environ, "NSA_CACHE": str(cache)},
                                     stdout=subprocess.PIPE, stderr=stderr, text=True)
        try:
            assert _wait_for(lambda: "waiting for another nsa process" in err.read_text()), err.read_text()
            assert child.poll() is None  # still waiting, not building
            corpus.mkdir(parents=True)
            for name in ("manifest.csv", "corpus.json"):
                (corpus / name).write_text("x")
        except BaseException:
            child.kill()
            raise
    out, _ = child.communicate(timeout=60)
    assert child.returncode == 0, err.read_text()
    assert out.strip() == str(corpus)
    assert f"pid {os.getpid()}" in err.read_text()  # it names who holds the lock


def test_two_threads_train_the_default_bank_once(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "bank-person-action-K10-x"
    trained: list[int] = []

    class Trained:
        def save(self, path: Path) -> None:
            path.mkdir(parents=True, exist_ok=True)
            (path / train.BANK_FILE).write_text("bank")

    def slow_train(*args: object, **kwargs: object) -> Trained:
        trained.append(threading.get_ident())
        time.sleep(0.5)
        return Trained()

    monkeypatch.setattr("nsa.corpus.default_corpus", lambda **k: tmp_path / "corpus")
    monkeypatch.setattr(train, "default_bank_folder", lambda *a: folder)
    monkeypatch.setattr("nsa.dataset.Dataset.load", staticmethod(lambda p: None))
    monkeypatch.setattr(train, "train_bank", slow_train)
    monkeypatch.setattr(train.Bank, "load", staticmethod(lambda p: "loaded"))
    got: list[object] = []
    threads = [threading.Thread(target=lambda: got.append(train.default_bank())) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert len(trained) == 1, "both trained the bank"
    assert sorted(type(g).__name__ for g in got) == ["Trained", "str"]  # the other loaded it


def test_the_cached_classifier_is_trained_once(tmp_path: Path) -> None:
    path = tmp_path / "bank-classifier-x.npz"
    trained: list[int] = []

    class Made:
        def save(self, p: Path) -> None:
            p.write_text("clf")

    def slow() -> Made:
        trained.append(1)
        time.sleep(0.5)
        return Made()

    got: list[object] = []
    run = lambda: got.append(bank_classifier._cached(path, lambda p: "loaded", slow, "classifier", "training"))  # noqa: E731
    threads = [threading.Thread(target=run) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert trained == [1] and "loaded" in got


def test_a_killed_builder_releases_the_lock(tmp_path: Path) -> None:
    target = tmp_path / "corpus"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from pathlib import Path; "
                               "from nsa.paths import build_lock\n"
                               f"with build_lock(Path({str(target)!r})):\n print('held', flush=True); time.sleep(60)"],
                              stdout=subprocess.PIPE, text=True)
    assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
    os.kill(holder.pid, signal.SIGKILL)
    holder.wait(10)
    done = threading.Event()

    def take() -> None:
        with build_lock(target):
            done.set()

    threading.Thread(target=take, daemon=True).start()
    assert done.wait(10), "a lock held by a dead process was not released"


@pytest.mark.parametrize("refusal", [(13, "Permission denied"), (30, "Read-only file system")])
def test_a_read_only_cache_still_loads_what_it_holds(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                    refusal: tuple[int, str]) -> None:
    """A pre-built cache mounted read-only (a container image): the lock file cannot be made, and
    there is nothing to build, so loading goes on without it instead of failing (root ignores file
    modes, so the refusal is made by hand)."""
    import builtins

    import nsa.paths as paths

    target = tmp_path / "bank-x"
    target.mkdir()
    real_open = builtins.open

    def read_only(file, mode="r", *a, **k):
        if str(file).endswith(".lock") and any(c in mode for c in "wa+"):
            raise OSError(*refusal, str(file))  # EACCES is a PermissionError, EROFS is not
        return real_open(file, mode, *a, **k)

    monkeypatch.setattr(builtins, "open", read_only)
    entered = []
    with paths.build_lock(target):
        entered.append(True)
    assert entered == [True] and not (tmp_path / ".bank-x.lock").exists()
