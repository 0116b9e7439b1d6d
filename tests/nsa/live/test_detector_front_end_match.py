"""A `--detector FILE` is fed the bank's features (one MFCC stream serves the bank and the
classifier), so a detector trained on other front-end settings than the bank's (another
`[features]` in config/model.toml, or a detector kept across an upgrade that changed the default
front end) must be refused in one line that names the file, the settings and the command that
rebuilds it; before, it was silently given features it was never trained on."""

from __future__ import annotations

from pathlib import Path

import pytest

from nsa.cli import main
from nsa.io.audio import save_audio


def _detector(tiny_corpus: Path, path: Path, **features: float) -> Path:
    from nsa.classify import ActionClassifier
    from nsa.dataset import Dataset
    from nsa.features import MfccConfig, mfcc
    from nsa.hmm.train import features_config

    cfg = MfccConfig.resolve(features_config(), **features)
    ds = Dataset.load(tiny_corpus)
    takes = [ds.load_take(r) for r in ds.takes]
    clf = ActionClassifier(features=cfg, calibrate=False, max_false_reject=0.0).fit(
        [mfcc(t.audio, t.sr, 60, config=cfg) for t in takes], [t.action for t in takes],
        [t.performer for t in takes])
    clf.save(path)
    return path


@pytest.fixture(scope="module")
def clip(corpus_clips, tmp_path_factory) -> Path:
    return save_audio(tmp_path_factory.mktemp("det") / "laugh.wav", corpus_clips["laugh"][: 48000], 48000)


def test_a_detector_of_other_front_end_settings_is_refused_in_one_line(tiny_corpus, tiny_bank_dir, clip,
                                                                       tmp_path, capsys) -> None:
    other = _detector(tiny_corpus, tmp_path / "other_floor.npz", level_floor_db=6.0)
    for argv in (["replay", str(clip), "--backend", "mock", "--fast", "--out", str(tmp_path / "o")],
                 ["synth", str(tiny_bank_dir), str(clip), "-o", str(tmp_path / "m.c3d")]):
        model = [] if argv[0] == "synth" else ["--model", str(tiny_bank_dir)]
        code = main(["-q", *argv, *model, "--detector", str(other), "--no-profile"])
        err = capsys.readouterr().err.strip()
        assert code == 1, err
        assert len(err.splitlines()) == 1 and err.startswith("nsa: error:"), err
        for needle in (str(other), "features", "level_floor_db", "nsa detect train"):
            assert needle in err, (needle, err)
    assert not (tmp_path / "m.c3d").exists()


def test_a_detector_of_the_banks_front_end_is_used(tiny_corpus, tiny_bank_dir, clip, tmp_path, capsys) -> None:
    same = _detector(tiny_corpus, tmp_path / "same.npz")
    code = main(["-q", "replay", str(clip), "--backend", "mock", "--fast", "--out", str(tmp_path / "o"),
                 "--model", str(tiny_bank_dir), "--detector", str(same), "--no-profile"])
    assert code == 0, capsys.readouterr().err
