"""Foundation fixtures: one small corpus per session (built through make_corpus into tmp), its
loaded takes and a preprocessor fitted on them. Other areas build their own with make_corpus.
And the small tracks corpus and bank that the tracks and live stream/idle modules share, built
once per run."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.shared_build import build_once

CORPUS_SEED = 7
CORPUS_PERFORMERS = 4  # P01, P03 female; P02, P04 male
CORPUS_TAKES = 2


@pytest.fixture(scope="session")
def small_corpus(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from nsa.corpus import make_corpus

    print(f"[seed] small corpus: seed={CORPUS_SEED}, {CORPUS_PERFORMERS} performers x {CORPUS_TAKES} takes")
    # The pristine voice: these tests check the generator's voice and face, not the channel
    # (tests/nsa/corpus/test_channel.py does).
    return make_corpus(tmp_path_factory.mktemp("foundation") / "corpus", performers=CORPUS_PERFORMERS,
                       takes=CORPUS_TAKES, seed=CORPUS_SEED, channel="none")


@pytest.fixture(scope="session")
def small_dataset(small_corpus: Path):
    from nsa.dataset import Dataset

    return Dataset.load(small_corpus)


@pytest.fixture(scope="session")
def small_takes(small_dataset):
    return small_dataset.load_takes()


@pytest.fixture(scope="session")
def small_prep(small_takes):
    from nsa.prep.pipeline import Preprocessor

    return Preprocessor(variance=0.95).fit(small_takes)


@pytest.fixture(scope="session")
def tracks_bank(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A small tracks corpus (2 performers x 2 takes, seed 3) and its 3-state bank, made by `nsa corpus
    make` and `nsa train`: (corpus, bank folder). Read-only. Five modules use it (tracks/test_tracks_drive,
    live/test_live_link_stream, test_vmc_stream, test_stream_idle, test_replay_idle): as a module fixture
    of test_tracks_drive that the others imported, each module built its own (~15 s each at load 3);
    now one build per run (tests/shared_build.py)."""
    from nsa.cli import main

    def build(root: Path) -> None:
        assert main(["-q", "corpus", "make", str(root / "c"), "--performers", "2", "--takes", "2", "--seed", "3",
                     "--motion", "tracks"]) == 0
        assert main(["-q", "train", str(root / "c"), "-o", str(root / "bank"), "--states", "3"]) == 0

    root = build_once(tmp_path_factory, "tracks-bank", build)
    return root / "c", root / "bank"
