"""Onset-prefix training (``nsa.hmm.bank_classifier.onset_prefixes``): a classifier trained also
on the prefixes the live pipeline classifies while it decides (an event's first 0.15-1.0 s)
names held-out world speakers' early prefixes better than one trained on whole events, and a
held-out world laugh streamed through the live pipeline with it is shown as a laugh by the
settle time; the live JSON keeps its keys. (Not the shipped default: on real voices it was no
better, docs/results/live_real_voices.md.)"""

from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from nsa.classify import ActionClassifier
from nsa.hmm.bank_classifier import PREFIX_S, WORLD_SPEAKERS, cached_world_clips, onset_prefixes, world_clips
from nsa.live.config import LiveConfig
from nsa.live.pipeline import LivePipeline
from nsa.live.sources import ArraySource
from nsa.markers import ACTIONS

SR, FPS = 48000, 60
TRAIN, HELD_OUT, FIRST = 20, 10, 200  # world speakers 1-20 learnt; 201-210 held out
WORLD_SEED = 0


@pytest.fixture(scope="module")
def world(tiny_bank):
    """Both recipes on a small world (the tiny bank's front end), and held-out speakers' events."""
    print(f"[seed] voice world {WORLD_SEED}: speakers 1-{TRAIN} learnt, {FIRST + 1}-{FIRST + HELD_OUT} held out")
    b = tiny_bank
    # speakers 1-20 are the first 20 of the default classifier's cached world, bit for bit what
    # world_clips makes of them, so a suite that has built that world does not synthesise them again
    Xa, ya, ga = cached_world_clips(ACTIONS, b.sr, b.fps, b.features, WORLD_SPEAKERS, 2, WORLD_SEED)
    learnt = {f"W{i + 1:03d}" for i in range(TRAIN)}
    X, y, g = (list(c) for c in zip(*[(A, a, s) for A, a, s in zip(Xa, ya, ga) if s in learnt]))
    Xt, yt, _ = world_clips(ACTIONS, b.sr, b.fps, b.features, HELD_OUT, WORLD_SEED, n_jobs=2, first=FIRST)
    with threadpool_limits(1):
        whole = ActionClassifier(fps=b.fps, sr=b.sr, features=b.features, max_false_reject=0.0).fit(X, y, g)
        prefix = ActionClassifier(fps=b.fps, sr=b.sr, features=b.features,
                                  max_false_reject=0.0).fit(*onset_prefixes(X, y, g, b.fps))
    return whole, prefix, Xt, yt


def test_onset_prefixes_cut_as_the_live_path_cuts() -> None:
    long, short = np.arange(100 * 13.0).reshape(100, 13), np.ones((30, 13))
    X, y, g = onset_prefixes([long, short], ["laugh", "yawn"], ["W001", "W002"], FPS)
    assert [len(a) for a in X] == [100, 30, 9, 24, 39, 54, 60, 9, 24]  # max(3, round(s * fps)) < len
    assert y == ["laugh", "yawn"] + ["laugh"] * 5 + ["yawn"] * 2 and g[2:7] == ["W001"] * 5
    assert all(np.array_equal(a, long[:len(a)]) for a in X[2:7])  # from the event's onset
    X2, _, _ = onset_prefixes([long, short], ["laugh", "yawn"], ["W001", "W002"], FPS, whole=False)
    assert [len(a) for a in X2] == [30, 9, 24, 39, 54, 60, 9, 24]  # the long event is never seen whole live
    cfg = LiveConfig.load()  # the first choice and the revisions of an event's first second (settle_s is later now)
    assert min(PREFIX_S) == cfg.first_s and max(PREFIX_S) <= cfg.settle_s
    assert np.allclose(np.diff(PREFIX_S[:-1]), cfg.revise_s)


@pytest.mark.slow  # the module's small world: ~10-15 s to generate on 2 loaded cores
def test_prefix_training_names_early_held_out_prefixes_better(world) -> None:
    whole, prefix, Xt, yt = world
    acc = {}
    with threadpool_limits(1):
        for name, clf in (("whole", whole), ("prefix", prefix)):
            acc[name] = {s: float(np.mean([clf.predict(A[:max(3, round(s * FPS))])[0] == t for A, t in zip(Xt, yt)]))
                         for s in (0.15, 0.4)}
    print(f"held-out world prefixes ({len(yt)} events): {acc}")
    for s in (0.15, 0.4):
        assert acc["prefix"][s] > acc["whole"][s], (s, acc)


def _session(bank, retarget, rig, clf):
    from nsa.cli import build_gate

    gate, clock = build_gate("mock", rig)
    return LivePipeline(bank, retarget, gate, classifier=clf, config=LiveConfig.load(), frame_clock=clock)


@pytest.mark.slow  # the module's small world: ~10-15 s to generate on 2 loaded cores
def test_a_held_out_world_laugh_is_shown_as_a_laugh_by_settle(world, tiny_bank, tiny_retarget, rig) -> None:
    from nsa.corpus.voice_world import world_take

    _, prefix, _, _ = world
    audio, _ = world_take(FIRST, "laugh", 1, WORLD_SEED, SR)  # speaker 201, never learnt
    pipe = _session(tiny_bank, tiny_retarget, rig, prefix)
    res = pipe.run(ArraySource(audio, SR))
    ev = res.events[0]
    cfg = pipe.cfg
    by_settle = [c for c in ev["choices"] if c["at_s"] - ev["onset_s"] <= cfg.settle_s + 1e-9]
    assert len(by_settle) >= 3  # provisional, first_s and revisions: the live path decided
    last = by_settle[-1]
    assert last["action"] == "laugh" and last["model"] is not None and last["confidence"] >= cfg.min_confidence, \
        [(c["at_s"], c["action"], round(c["confidence"], 2)) for c in ev["choices"]]
    assert tiny_bank.entries[last["model"]].action == "laugh"


@pytest.mark.slow  # the module's small world: ~10-15 s to generate on 2 loaded cores
def test_live_json_keys_are_unchanged(world, tiny_bank, tiny_retarget, rig) -> None:
    from nsa.corpus.voice_world import world_take

    _, prefix, _, _ = world
    audio, _ = world_take(FIRST + 1, "sneeze", 1, WORLD_SEED, SR)
    res = _session(tiny_bank, tiny_retarget, rig, prefix).run(ArraySource(audio, SR)).to_json()
    # session 29 added nsa_version (which nsa wrote the document; docs/JSON.md); none renamed
    assert set(res) == {"stop_reason", "frames", "seconds", "events", "stats", "recording", "nsa_version"}
    # session 21 added ood_fraction and synthesis (events) and ood_fraction (choices); session 22
    # speech_prefix_s and start_s / end_s, replay's names for the span (events); none renamed
    ev = res["events"][0]
    assert set(ev) == {"onset_s", "offset_s", "start_s", "end_s", "action", "model", "confidence", "revisions",
                       "choices", "ood_fraction", "synthesis", "speech_prefix_s"}
    assert (ev["start_s"], ev["end_s"]) == (ev["onset_s"], ev["offset_s"])
    assert set(res["events"][0]["choices"][0]) == {"at_s", "applied_at_s", "action", "model", "confidence", "probs",
                                                   "ood_fraction"}
    assert {"latency", "lag_frames", "lag_ms", "fps", "ring", "gate", "fault"} <= set(res["stats"])
