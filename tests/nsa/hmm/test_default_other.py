"""The default classifier with `other` learnt from the voice world's speech and generated
non-vocal sounds (``train_bank_classifier(other=True)``, nsa.hmm.bank_classifier.other_clips; not
shipped: 25 % of the real target clips fall to it, docs/results/classifier_open_set.md): speakers
of the voice world it never heard talking are `other`, at the classifier and through replay (an
utterance animates nothing), while their laughs, cries, sneezes and yawns are not rejected
beyond the 5 % budget, and the demo's four-action clip still replays as four right events."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.hmm.bank_classifier import SPEECH, WORLD_SEED, WORLD_SPEAKERS, world_clips
from nsa.markers import ACTIONS

HELD_OUT = 300  # first held-out world speaker (the classifier learnt 0 .. WORLD_SPEAKERS - 1)


@pytest.fixture(scope="module")
def shipped():
    """The default bank, the classifier trained on it with `other` (the world's events and the
    generated clips are cached; the fit takes seconds) and the world-adapted bank replay uses
    with the default bank (as `nsa replay` without --model or a profile)."""
    from nsa.hmm.bank_classifier import train_bank_classifier
    from nsa.hmm.train import default_bank
    from nsa.hmm.world_bank import world_adapted

    bank = default_bank()
    return bank, train_bank_classifier(bank, other=True), world_adapted(bank)


def test_held_out_speakers_talking_are_other(shipped) -> None:
    from threadpoolctl import threadpool_limits

    bank, clf, _ = shipped
    assert HELD_OUT > WORLD_SPEAKERS and "other" in clf.classes_
    print(f"[seed] voice world {WORLD_SEED}, speakers {HELD_OUT + 1}-{HELD_OUT + 10} talking")
    X, _, _ = world_clips((SPEECH,), bank.sr, bank.fps, bank.features, 10, WORLD_SEED, n_jobs=2, first=HELD_OUT)
    with threadpool_limits(1):
        got = [clf.predict(A)[0] for A in X]
    print(got)
    assert len(X) == 10 and got.count("other") >= 8


@pytest.mark.slow  # 40 world takes synthesised (~15 s at load 2)
def test_held_out_speakers_actions_are_not_rejected_beyond_the_budget(shipped) -> None:
    from threadpoolctl import threadpool_limits

    bank, clf, _ = shipped
    print(f"[seed] voice world {WORLD_SEED}, speakers {HELD_OUT + 1}-{HELD_OUT + 10}")
    X, y, _ = world_clips(ACTIONS, bank.sr, bank.fps, bank.features, 10, WORLD_SEED, n_jobs=2, first=HELD_OUT)
    with threadpool_limits(1):
        got = [clf.predict(A)[0] for A in X]
    rejected = np.mean([g == "other" for g in got])
    acc = np.mean([g == t for g, t in zip(got, y)])
    print(f"held-out world targets: {rejected:.3f} rejected, accuracy {acc:.3f}")
    assert len(X) == 40 and rejected <= 0.05 and acc >= 0.75


def test_an_utterance_replays_with_no_animated_event(shipped, rng) -> None:
    from nsa.corpus.voice_world import world_speech
    from nsa.live.replay import synthesize_clip

    bank, clf, wbank = shipped
    print(f"[seed] voice world {WORLD_SEED}, speakers {HELD_OUT + 11}-{HELD_OUT + 12} talking")
    parts = [rng.normal(0, 1e-3, bank.sr)]
    for i in (HELD_OUT + 10, HELD_OUT + 11):
        x, _ = world_speech(i, 1, WORLD_SEED, bank.sr)
        parts += [0.5 * x / np.abs(x).max(), rng.normal(0, 1e-3, bank.sr)]
    _, info = synthesize_clip(wbank, np.concatenate(parts).astype(np.float32), clf)
    print([(round(e["start_s"], 2), e["action"], e["animated"]) for e in info["events"]])
    assert info["events"] and not any(e["animated"] for e in info["events"]) and info["action"] == "none"


@pytest.mark.slow  # a 20 s clip synthesised through the default bank
def test_the_demo_clip_still_replays_as_four_right_events(shipped) -> None:
    from nsa.app.demo import demo_clips, demo_stream
    from nsa.live.replay import synthesize_clip

    bank, clf, wbank = shipped
    sig, placed = demo_stream(demo_clips(bank.sr), bank.sr)
    _, info = synthesize_clip(wbank, sig, clf)
    got = [(e["action"], e["animated"]) for e in info["events"]]
    print(got, [p.label for p in placed])
    assert got == [(p.label, True) for p in placed]
