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


def test_the_demo_clip_is_four_events_with_the_right_actions_under_the_shipped_defaults() -> None:
    """The demo's stream (one take per action by the unseen performer P09) through replay's
    choice with no profile and no --model: the world-adapted default bank and the default
    classifier (both cached; the first use builds the voice world, ~1-2 min on 2 cores)."""
    from threadpoolctl import threadpool_limits

    from nsa.app.demo import demo_clips, demo_stream
    from nsa.hmm.bank_classifier import default_classifier
    from nsa.hmm.synth import far_fraction
    from nsa.hmm.train import default_bank
    from nsa.live.choose import choose_model
    from nsa.live.config import LiveConfig
    from nsa.live.events import EventDetector, clip_events
    from nsa.markers import ACTIONS

    with threadpool_limits(1):
        bank = default_bank()
        clf = default_classifier(bank)
        wb = world_adapted(bank)
        sig, placed = demo_stream(demo_clips(bank.sr, int(bank.fps)), bank.sr)
        A = wb.audio_features(sig)
        events = clip_events(sig, wb.sr, float(wb.fps), A, wb.features,
                             EventDetector(fps=float(wb.fps), **dict(LiveConfig.load().detect)))
        chosen = [(choose_model(wb, A[e.onset:e.offset], clf, 0.0), A[e.onset:e.offset]) for e in events]
    print("demo events:", [(c.action, c.model, round(far_fraction(wb.model(c.model), Ae), 3)) for c, Ae in chosen])
    assert [c.action for c, _ in chosen] == list(ACTIONS) == [p.label for p in placed]
    assert all(wb.entries[c.model].action == c.action for c, _ in chosen)
    assert all(far_fraction(wb.model(c.model), Ae) < 0.1 for c, Ae in chosen)  # corpus voices stay in distribution
