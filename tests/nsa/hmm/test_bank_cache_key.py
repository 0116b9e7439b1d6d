"""The default bank's cache key (``nsa.hmm.train.default_bank_folder``) reads what a corpus holds,
not how its build went: two builds of the same corpus share one bank (corpus.json's
``build_seconds`` is a timing), and a corpus that holds anything else gets a new one."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from nsa.errors import InputError
from nsa.hmm.train import BUILD_RECORD_FIELDS, default_bank_folder


@pytest.fixture(scope="module")
def one_take(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from nsa.corpus import make_corpus

    print("[seed] one-take corpus: 0")
    return make_corpus(tmp_path_factory.mktemp("key") / "c", performers=1, takes=1, seed=0,
                       actions=("laugh",), workers=1)


def _copy(corpus: Path, to: Path, edit=None) -> Path:
    out = Path(shutil.copytree(corpus, to))
    if edit is not None:
        meta = json.loads((out / "corpus.json").read_text())
        edit(meta)
        (out / "corpus.json").write_text(json.dumps(meta, indent=1))
    return out


@pytest.fixture(autouse=True)
def _cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("NSA_CACHE", str(tmp_path / "cache"))


def test_two_builds_of_one_corpus_share_a_bank(one_take: Path, tmp_path: Path) -> None:
    from nsa.corpus import make_corpus

    again = make_corpus(tmp_path / "again", performers=1, takes=1, seed=0, actions=("laugh",), workers=1)
    assert default_bank_folder(again) == default_bank_folder(one_take)
    # the same corpus whose build took another time, and its record written another way
    slower = _copy(one_take, tmp_path / "slower", lambda m: m.update(build_seconds=m["build_seconds"] + 41.5))
    assert (slower / "corpus.json").read_bytes() != (one_take / "corpus.json").read_bytes()
    assert default_bank_folder(slower) == default_bank_folder(one_take)
    compact = _copy(one_take, tmp_path / "compact")
    (compact / "corpus.json").write_text(json.dumps(json.loads((one_take / "corpus.json").read_text())))
    assert default_bank_folder(compact) == default_bank_folder(one_take)
    assert BUILD_RECORD_FIELDS == ("build_seconds",)


def test_a_corpus_that_holds_anything_else_gets_a_new_bank(one_take: Path, tmp_path: Path) -> None:
    key = default_bank_folder(one_take)

    def voice(m: dict) -> None:
        m["performers"][0]["f0"] += 1.0

    def draw(m: dict) -> None:
        m["takes"][0]["lag_s"] += 0.001

    def version(m: dict) -> None:
        m["generator_version"] += 1

    for i, edit in enumerate((voice, draw, version)):
        assert default_bank_folder(_copy(one_take, tmp_path / f"e{i}", edit)) != key, edit.__name__
    renamed = _copy(one_take, tmp_path / "manifest")
    (renamed / "manifest.csv").write_text((renamed / "manifest.csv").read_text().replace("P01_laugh_01,", "P01_laugh_1,"))
    assert default_bank_folder(renamed) != key
    # the mode, K and the model config stay in the key
    assert default_bank_folder(one_take, 9) != key
    assert default_bank_folder(one_take, mode="action") != key
    # and the folder lives in the cache, whichever folder the corpus was read from
    assert key.parent == Path(str(tmp_path / "cache"))
    assert default_bank_folder(_copy(one_take, tmp_path / "elsewhere" / "c")) == key


def test_an_unreadable_corpus_record_is_refused_in_one_line(one_take: Path, tmp_path: Path) -> None:
    broken = _copy(one_take, tmp_path / "broken")
    (broken / "corpus.json").write_text("{not json")
    with pytest.raises(InputError, match=r"corpus\.json.*not JSON"):
        default_bank_folder(broken)
    (broken / "corpus.json").write_text("[1, 2]")
    with pytest.raises(InputError, match="not a JSON object"):
        default_bank_folder(broken)
