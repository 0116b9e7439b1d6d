"""Foundation fixtures: one small corpus per session (built through make_corpus into tmp), its
loaded takes and a preprocessor fitted on them. Other areas build their own with make_corpus."""

from __future__ import annotations

from pathlib import Path

import pytest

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
