"""`nsa detect train DIR -o FILE` on one person's own clips (the README's command; a speaker is a file
name up to its first `_`, so a user's recordings are one speaker) cannot be cross-validated
speaker-disjointly. Before, the default `--cv 5` ended in sklearn's traceback, exit 1, after writing
the classifier. Now: without `--cv` the classifier is written and the CV is skipped with one warning
line (JSON `cv_skipped` says why); an explicit `--cv N` the clips cannot give is a one-line error
before any training, nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nsa.cli import main
from tests.nsa.test_classify import _clip, sf_write


@pytest.fixture
def my_clips(tmp_path: Path) -> Path:
    """Three laughs and three sneezes of one speaker ("me")."""
    for i, label in enumerate(("laugh", "sneeze")):
        (tmp_path / "mine" / label).mkdir(parents=True)
        for k in range(3):
            sf_write(tmp_path / "mine" / label / f"me_{k}.wav", _clip(np.random.default_rng(10 * i + k), label))
    return tmp_path / "mine"


def test_one_speakers_clips_train_without_the_default_cv(my_clips, tmp_path, capsys, caplog) -> None:
    code = main(["detect", "train", str(my_clips), "-o", str(tmp_path / "det.npz"), "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "Traceback" not in err
    doc = json.loads(out)
    assert "cv" not in doc and "1 speaker" in doc["cv_skipped"] and str(my_clips) in doc["cv_skipped"], doc
    assert (tmp_path / "det.npz").is_file()
    warned = [r for r in caplog.records if "cross-validation skipped" in r.getMessage()]
    assert len(warned) == 1 and warned[0].levelname == "WARNING", caplog.text


def test_an_explicit_cv_the_clips_cannot_give_is_a_one_line_error(my_clips, tmp_path, capsys) -> None:
    code = main(["-q", "detect", "train", str(my_clips), "-o", str(tmp_path / "det.npz"), "--cv", "2"])
    err = capsys.readouterr().err.strip()
    assert code == 1, err
    assert len(err.splitlines()) == 1 and err.startswith("nsa: error:"), err
    for needle in (str(my_clips), "--cv", "1 speaker", "--cv 0"):
        assert needle in err, (needle, err)
    assert not (tmp_path / "det.npz").exists(), "written before the CV was refused"
