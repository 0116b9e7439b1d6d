"""The cough-and-sigh gate on the voice world (``train_nontarget_gate``, opt-in): its clips are the
world's targets, the bank's takes and the same speakers' coughs and sighs, each with its source,
cached and read back as built; trained on a small world, held-out speakers' coughs and sighs are
gated far more often than their targets, and a classifier carrying it keeps its file."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.hmm.bank_classifier import (bank_takes, cached_nontarget_clips, cached_world_clips, nontarget_gate_clips,
                                     train_bank_classifier, train_nontarget_gate)

SPEAKERS = 20
HELD_OUT = 500  # first held-out speaker: no other test or study uses 500 up


def test_its_clips_are_the_worlds_targets_the_banks_takes_and_the_same_speakers_coughs_and_sighs(
        small_bank, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    X, labels, groups, sources = nontarget_gate_clips(small_bank, speakers=4, n_jobs=1, worlds=(None,),
                                                      nontarget_worlds=(4, 8))
    takes = len(bank_takes(small_bank)[0])
    assert len(X) == len(labels) == len(groups) == len(sources) == 4 * 2 + takes + 2 * 4 * 2
    assert sources.count("world4") == 4 * 2 + takes  # the bank's takes count as the shipped world's
    assert sources.count("nontarget4") == sources.count("nontarget8") == 8
    assert {lab for lab, s in zip(labels, sources) if s.startswith("nontarget")} == {"cough", "sigh"}
    assert {g for g, s in zip(groups, sources) if s.startswith("nontarget")} == {"W001", "W002", "W003", "W004"}
    assert len(list(tmp_path.glob("nontarget-*.npz"))) == 2  # one file per version
    X2, y2, g2 = cached_nontarget_clips(small_bank.sr, small_bank.fps, small_bank.features, 4, n_jobs=1, version=8)
    assert (y2, g2) == (labels[-8:], groups[-8:])
    assert all(np.allclose(a, b, atol=1e-4) for a, b in zip(X2, X[-8:]))
    assert len(list(tmp_path.glob("nontarget-*.npz"))) == 2


@pytest.mark.slow
def test_held_out_coughs_and_sighs_are_gated_far_more_than_targets(small_bank, tmp_path, monkeypatch) -> None:
    # ~40 s: a 20-speaker world and its coughs and sighs, then 20 held-out speakers of each
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    b = small_bank
    gate = train_nontarget_gate(b, speakers=SPEAKERS, n_jobs=1, alpha=0.05, worlds=(None,), nontarget_worlds=(4,))
    Xt, yt, _ = cached_world_clips(("laugh", "sneeze"), b.sr, b.fps, b.features, SPEAKERS, n_jobs=1, first=HELD_OUT)
    Xn, yn, _ = cached_nontarget_clips(b.sr, b.fps, b.features, SPEAKERS, n_jobs=1, first=HELD_OUT)
    # asked with the true action for targets, and for coughs and sighs with either action a classifier might name
    targets = np.mean([gate.gated(A, a) is not None for A, a in zip(Xt, yt)])
    others = np.mean([any(gate.gated(A, a) is not None for a in ("laugh", "sneeze")) for A in Xn])
    print(f"held-out targets gated {targets:.3f}, coughs and sighs {others:.3f} ({len(Xt)}, {len(Xn)} clips)")
    assert others >= 0.4 and others >= 4 * targets
    clf = train_bank_classifier(b, speakers=SPEAKERS, n_jobs=1)
    assert clf is not None and clf.nontarget_gate_ is None  # opt-in: the default training adds none
    back = type(clf).load(clf.with_nontarget_gate(gate).save(tmp_path / "clf"))
    assert [back.predict(A) for A in Xn] == [clf.predict(A) for A in Xn]
