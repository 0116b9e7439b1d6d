"""The default bank's audio widened to the voice world (nsa.hmm.world_bank): only the audio
emissions move, voices outside the corpus fit it better, and it is cached."""

from __future__ import annotations

import numpy as np

from nsa.hmm.world_bank import world_adapted

WORLD, ADAPT = 4, 3  # a small world (speakers), of which the first ADAPT adapt the bank


def test_world_adapted_bank_fits_new_voices_better_and_keeps_its_motion(small_bank, tmp_path, monkeypatch) -> None:
    from nsa.hmm.bank_classifier import cached_world_clips
    from nsa.hmm.synth import far_fraction

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    print("[seed] voice world: 0")
    wb = world_adapted(small_bank, ADAPT, world_speakers=WORLD)
    assert wb.names == small_bank.names and wb.adaptation is None
    for name in small_bank.names:
        a, b = small_bank.model(name), wb.model(name)
        np.testing.assert_array_equal(a.train_visual_, b.train_visual_)  # the motion side untouched
        np.testing.assert_array_equal(a.transmat_, b.transmat_)
        assert not np.allclose(a.audio_means_, b.audio_means_)
    # the world speaker left out of the adaptation: its events are less out of distribution
    X, y, groups = cached_world_clips(("laugh", "sneeze"), small_bank.sr, small_bank.fps, small_bank.features, WORLD)
    held = [(A, lab) for A, lab, g in zip(X, y, groups) if g == f"W{WORLD:03d}"]
    assert held

    def ood(bank) -> float:
        return float(np.mean([min(far_fraction(bank.model(n), A) for n in bank.names
                                  if bank.entries[n].action == lab) for A, lab in held]))

    before, after = ood(small_bank), ood(wb)
    print(f"held-out world voice: OOD {before:.3f} -> {after:.3f}")
    assert after < before
    files = list(tmp_path.glob("bank-world-*.npz"))
    assert len(files) == 1
    again = world_adapted(small_bank, ADAPT, world_speakers=WORLD)
    assert list(tmp_path.glob("bank-world-*.npz")) == files
    np.testing.assert_array_equal(again.model(wb.names[0]).audio_means_, wb.model(wb.names[0]).audio_means_)


def test_a_bank_carrying_a_users_clips_or_one_action_is_left_alone(small_bank) -> None:
    from nsa.hmm.bank import AdaptationClips, Bank, BankEntry

    one = next(iter(small_bank.entries.values()))
    lone = Bank([BankEntry(one.name, one.model, one.person, one.action)], small_bank.preprocessor,
                small_bank.features, small_bank.sr, small_bank.fps)
    assert world_adapted(lone, ADAPT, world_speakers=WORLD) is lone
    A = one.model.train_audio_[:100]
    user = Bank(list(small_bank.entries.values()), small_bank.preprocessor, small_bank.features, small_bank.sr,
                small_bank.fps, small_bank.mode, AdaptationClips.from_clips([(A, one.action)] * 3))
    assert world_adapted(user, ADAPT, world_speakers=WORLD) is user
