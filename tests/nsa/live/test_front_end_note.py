"""A user's bank whose front-end settings are not this nsa's default still runs as trained, and
one line (INFO) says so where replay, live, synth and adapt load it: without it nothing tells the
user that a retrain moves the bank to the default (nsa.app.front_end_note)."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import pytest

from nsa.app.front_end_note import front_end_note
from nsa.cli import _live_bank, main
from nsa.hmm.bank import AdaptationClips, Bank
from nsa.hmm.takes import features_config
from nsa.io.audio import save_audio

NOTE_LOGGER = "nsa.app.front_end_note"


def _with_features(bank: Bank, path: Path, adaptation: AdaptationClips | None = None, **changes) -> Path:
    other = Bank(list(bank.entries.values()), bank.preprocessor, dataclasses.replace(bank.features, **changes),
                 bank.sr, bank.fps, bank.mode, adaptation)
    return other.save(path)


def _notes(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == NOTE_LOGGER]


def test_a_bank_on_the_default_front_end_gets_no_line(tiny_bank, tiny_bank_dir, caplog) -> None:
    caplog.set_level(logging.INFO, logger=NOTE_LOGGER)
    assert front_end_note(tiny_bank, tiny_bank_dir) is None
    _live_bank(str(tiny_bank_dir))
    assert _notes(caplog) == []


def test_an_older_front_end_bank_runs_as_trained_and_says_so_once(tiny_bank, corpus_clips, tmp_path, caplog) -> None:
    caplog.set_level(logging.INFO, logger=NOTE_LOGGER)
    default = features_config().floors
    other = "relative" if default != "relative" else "absolute"  # what an older (or newer) nsa trained on
    path = _with_features(tiny_bank, tmp_path / "old", floors=other)
    bank = _live_bank(str(path))  # replay and live load a --model bank here
    assert bank.features.floors == other  # it computes what it was trained on
    (line,) = _notes(caplog)
    assert str(path) in line and f"floors {other!r}, the default {default!r}" in line
    assert "it runs as trained" in line and "nsa train DATA -o FILE" in line and "nsa adapt" not in line
    assert "\n" not in line

    caplog.clear()
    clip = save_audio(tmp_path / "laugh.wav", corpus_clips["laugh"][: 48000], 48000)
    assert main(["synth", str(path), str(clip), "-o", str(tmp_path / "m.c3d"), "--whole-clip"]) == 0
    assert len(_notes(caplog)) == 1

    caplog.clear()
    clips = tmp_path / "mine" / "laugh"
    clips.mkdir(parents=True)
    for i in range(3):
        save_audio(clips / f"me_{i}.wav", corpus_clips["laugh"][: 48000], 48000)
    assert main(["adapt", str(path), str(tmp_path / "mine"), "-o", str(tmp_path / "adapted.npz")]) == 0
    assert len(_notes(caplog)) == 1


def test_an_adapted_bank_is_told_to_adapt_again(tiny_bank, tmp_path) -> None:
    A = next(iter(tiny_bank.entries.values())).model.train_audio_[:60]
    other = "relative" if features_config().floors != "relative" else "absolute"
    path = _with_features(tiny_bank, tmp_path / "adapted", AdaptationClips.from_clips([(A, "laugh")] * 3),
                          floors=other)
    line = front_end_note(Bank.load(path), path)
    assert line is not None and "then nsa adapt it again" in line
