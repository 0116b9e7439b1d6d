"""The embedded default corpus: where it is cached, and built there on first use only (the
generator, ``nsa.corpus.make``, and its scipy.signal are imported only to build it)."""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

from nsa.corpus.versions import GENERATOR_VERSION
from nsa.paths import build_lock, cache_dir

log = logging.getLogger(__name__)


def default_corpus(performers: int = 8, takes: int = 8, seed: int = 0, channel: str = "world",
                   motion: str = "markers") -> Path:
    """The embedded default corpus, built once into nsa.paths.cache_dir() and reused.

    Keyed by GENERATOR_VERSION and the parameters; a folder without a manifest (an interrupted
    build cannot produce one, since builds are renamed into place whole) is rebuilt. ``motion``
    "tracks": the same takes (the same audio, byte for byte) with the face as blendshape weights.
    """
    path = default_corpus_path(performers, takes, seed, channel, motion)
    if (path / "manifest.csv").is_file() and (path / "corpus.json").is_file():
        return path
    from nsa.corpus.make import make_corpus

    with build_lock(path):  # a second process waits, then finds the first one's corpus
        if (path / "manifest.csv").is_file() and (path / "corpus.json").is_file():
            return path
        _remove_dead_builds(path)
        log.info("building the default corpus (%d performers x %d takes%s) into %s", performers, takes,
                 "" if motion == "markers" else f", {motion}", path)
        return make_corpus(path, performers=performers, takes=takes, seed=seed, replace=False,
                           channel=channel, motion=motion)


def default_corpus_path(performers: int = 8, takes: int = 8, seed: int = 0, channel: str = "world",
                        motion: str = "markers") -> Path:
    """Where ``default_corpus`` keeps the corpus of these parameters (built or not)."""
    suffix = ("" if channel == "world" else f"-{channel}") + ("" if motion == "markers" else f"-{motion}")
    return cache_dir() / f"corpus-v{GENERATOR_VERSION}-p{performers}-t{takes}-s{seed}{suffix}"


def _remove_dead_builds(path: Path) -> None:
    """Delete hidden build folders beside ``path`` left by processes that no longer exist."""
    for debris in path.parent.glob(f".{path.name}.building-*"):
        try:
            pid = int(debris.name.rsplit(".building-", 1)[1].split("-")[0])
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(debris, ignore_errors=True)
        except (ValueError, IndexError, PermissionError):
            continue
