"""The shipped default action classifier (nsa.hmm.bank_classifier): trained on the synthetic
voice world (not on the bank's corpus), it picks the actions of corpus voices the default bank
never heard at least as well as the bank's per-model likelihoods, and those of real voices
clearly better; cached per front end and action set."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from nsa.hmm.bank_classifier import (EVENT_ON_DB, bank_takes, cached_world_clips, default_classifier, event_span,
                                     train_bank_classifier, training_clips)
from nsa.markers import ACTIONS

SMALL_WORLD = 3  # speakers: enough to fit the two-action classifier of small_bank in a test


def test_training_clips_are_world_events_and_the_banks_takes(small_bank, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    X, y, groups = training_clips(small_bank, speakers=SMALL_WORLD, n_jobs=1)
    takes = sum(len(e.model.lengths_) for e in small_bank.entries.values())
    assert len(X) == len(y) == len(groups) == 2 * SMALL_WORLD + takes
    assert sorted(set(y)) == ["laugh", "sneeze"]
    assert sorted(set(groups)) == ["P01", "P02", "W001", "W002", "W003"]
    for A in X:  # each an event: it starts where the detector would start one
        assert A.shape[1] == small_bank.features.numcep and len(A) >= 3
        assert A[0, 0] * 10 / np.log(10) >= EVENT_ON_DB
    Xb, _, _ = bank_takes(small_bank)
    assert all(np.array_equal(a, b) for a, b in zip(X[2 * SMALL_WORLD:], Xb))
    # the world's events are cached per front end and read back as they were built: one file for
    # the pair and one for each action's own takes (cached_world_clips), no more
    assert len(list(tmp_path.glob("voice-world-*.npz"))) == 3
    X2, y2, g2 = cached_world_clips(("laugh", "sneeze"), small_bank.sr, small_bank.fps, small_bank.features,
                                    SMALL_WORLD, n_jobs=1)
    assert (y2, g2) == (y[:2 * SMALL_WORLD], groups[:2 * SMALL_WORLD])
    assert all(np.allclose(a, b, atol=1e-4) for a, b in zip(X2, X))


def test_training_clips_of_another_world_version_are_that_worlds_and_cached_apart(small_bank, tmp_path,
                                                                                 monkeypatch) -> None:
    """``version`` reaches the world's takes and the cache key; None is the shipped world's key."""
    from nsa.corpus.voice_world import WORLD_VERSION
    from nsa.hmm.bank_classifier import world_clips
    from nsa.hmm.world_bank import world_adapted

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    b = small_bank
    X4, y4, _ = training_clips(b, speakers=2, n_jobs=1)
    X6, y6, g6 = training_clips(b, speakers=2, n_jobs=1, version=6)
    assert y6 == y4 and len(list(tmp_path.glob("voice-world-*.npz"))) == 2 * 3  # per version: the pair's, each action's
    Xw, yw, gw = world_clips(("laugh", "sneeze"), b.sr, b.fps, b.features, 2, n_jobs=1, version=6)
    assert (yw, gw) == (y6[:4], g6[:4]) and all(np.allclose(a, c, atol=1e-4) for a, c in zip(X6, Xw))
    assert not all(a.shape == c.shape and np.allclose(a, c) for a, c in zip(X6[:4], X4[:4]))
    training_clips(b, speakers=2, n_jobs=1, version=WORLD_VERSION)  # the shipped world's cache, not a third
    assert len(list(tmp_path.glob("voice-world-*.npz"))) == 2 * 3
    world_adapted(b, speakers=2, world_speakers=2, version=6)
    world_adapted(b, speakers=2, world_speakers=2)
    assert len(list(tmp_path.glob("bank-world-*.npz"))) == 2


def test_event_span_cuts_what_the_detector_would() -> None:
    # nats above the floor: 13 dB (starts an event), 5.2 dB (keeps it), 2.6 dB (ends it)
    e = np.r_[np.zeros(30), np.full(20, 3.0), np.full(10, 1.2), np.full(10, 0.6), np.zeros(40)]
    A = np.column_stack([e, np.zeros((len(e), 12))])
    cut = event_span(A)
    assert len(cut) == 30 and cut[0, 0] == 3.0 and cut[-1, 0] == 1.2
    quiet = np.zeros((50, 13))
    assert event_span(quiet) is quiet


@pytest.fixture(scope="module")
def shipped():
    """The default bank (cached; 8 synthetic performers) and its default classifier (cached:
    the first use builds the voice world, ~1-4 min on 2 cores)."""
    from nsa.hmm.train import default_bank

    bank = default_bank()
    return bank, default_classifier(bank)


@pytest.fixture(scope="module")
def unseen_voices(shipped):
    """One take per action of two performers the default bank never heard (P09, P10 of the
    default corpus's seed), through the corpus's recording channel: their first event."""
    from nsa.corpus.make import TakeSpec, generate_take
    from nsa.live.events import EventDetector, detect_events

    bank = shipped[0]
    print("[seed] unseen voices: 0 (performers 9-10)")
    out = []
    for perf in (8, 9):
        for action in ACTIONS:
            audio = generate_take(TakeSpec(perf, action, 1, 0, 60, 48000, 0.3, 1.5))[0]
            A = bank.audio_features(np.asarray(audio, dtype=float))
            ev = detect_events(A[:, 0], EventDetector(fps=bank.fps))[0]
            out.append((A[ev.onset:ev.offset], action))
    return out


def test_default_choice_beats_the_banks_on_unseen_voices(shipped, unseen_voices) -> None:
    from threadpoolctl import threadpool_limits

    bank, clf = shipped
    assert clf is not None and set(clf.classes_) == set(ACTIONS) and clf.reject_below_ == 0.0
    with threadpool_limits(1):  # 13x13 triangular solves: BLAS threads only cost (as nsa's CLI sets)
        clf_acc = np.mean([clf.predict(A)[0] == a for A, a in unseen_voices])
        bank_acc = np.mean([bank.classify_action(A)[0] == a for A, a in unseen_voices])
    print(f"unseen synthetic voices: classifier {clf_acc:.3f}, bank per-model max {bank_acc:.3f}")
    assert clf_acc >= bank_acc and clf_acc >= 0.85


def test_default_choice_holds_on_world_speakers_it_never_heard(shipped) -> None:
    """Speakers 201-215 of the voice world (the classifier learnt speakers 1-120): the held-out
    world speakers are the dev set the world's ranges were judged on (docs/results/real_voices.md:
    0.87 on 60 of them)."""
    from threadpoolctl import threadpool_limits

    from nsa.hmm.bank_classifier import WORLD_SEED, WORLD_SPEAKERS, world_clips

    bank, clf = shipped
    print(f"[seed] voice world: {WORLD_SEED} (speakers 201-215)")
    X, y, groups = world_clips(ACTIONS, bank.sr, bank.fps, bank.features, 15, WORLD_SEED, n_jobs=2, first=200)
    assert groups[0] == "W201" and int(groups[-1][1:]) == 215 > WORLD_SPEAKERS  # none of them learnt
    clips = list(zip(X, y))
    with threadpool_limits(1):
        pred = [clf.predict(A)[0] for A, _ in clips]
    recall = {a: np.mean([p == a for p, (_, t) in zip(pred, clips) if t == a]) for a in ACTIONS}
    acc = np.mean([p == t for p, (_, t) in zip(pred, clips)])
    print(f"held-out world speakers: accuracy {acc:.3f}, recall {recall}")
    assert len(clips) == 15 * len(ACTIONS) and acc >= 0.8 and min(recall.values()) >= 0.6


def test_cached_per_bank(small_bank, tmp_path, monkeypatch, caplog) -> None:
    import logging

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    with caplog.at_level(logging.INFO, logger="nsa.hmm.bank_classifier"):
        first = default_classifier(small_bank, speakers=SMALL_WORLD, n_jobs=1)
    # the one slow first use says it is slow and happens once (a new user waits here after `make demo`)
    trained = [r.getMessage() for r in caplog.records if "training the default action classifier" in r.getMessage()]
    assert len(trained) == 1 and "once per bank, then cached" in trained[0] and "minutes" in trained[0]
    files = list(tmp_path.glob("bank-classifier-*.npz"))
    assert len(files) == 1 and first.classes_ == ("laugh", "sneeze")
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="nsa.hmm.bank_classifier"):
        again = default_classifier(small_bank, speakers=SMALL_WORLD, n_jobs=1)
    assert not [r for r in caplog.records if "training" in r.getMessage()]
    A = small_bank.entries[next(iter(small_bank.entries))].model.train_audio_[:200]
    np.testing.assert_allclose(again.log_proba(A), first.log_proba(A))
    from nsa.hmm.bank import Bank, BankEntry

    one = next(iter(small_bank.entries.values()))
    lone = Bank([BankEntry(one.name, one.model, one.person, one.action)], small_bank.preprocessor,
                small_bank.features, small_bank.sr, small_bank.fps)
    assert default_classifier(lone, speakers=SMALL_WORLD) is None  # one action: nothing to classify
    assert list(tmp_path.glob("bank-classifier-*.npz")) == files


def test_real_voices_default_classifier_beats_the_bank(shared_data) -> None:
    """On the real target clips of ../shared/data/nonverbal (never seen in training), the shipped
    default choice is well above the bank's likelihoods (25 %, chance, when measured)."""
    from threadpoolctl import threadpool_limits

    from nsa.hmm.train import default_bank
    from nsa.io.audio import load_audio

    folder = shared_data / "nonverbal"
    with (folder / "manifest.csv").open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["label"] in ACTIONS]
    with threadpool_limits(1):
        bank = default_bank()
        clf = default_classifier(bank)
        clf_right = bank_right = 0
        for r in rows:
            A = bank.audio_features(load_audio(folder / r["file"], bank.sr).samples)
            clf_right += clf.predict(A)[0] == r["label"]
            bank_right += bank.classify_action(A)[0] == r["label"]
    clf_acc, bank_acc = clf_right / len(rows), bank_right / len(rows)
    print(f"real voices ({len(rows)} clips): default classifier {clf_acc:.3f}, bank {bank_acc:.3f}")
    assert clf_acc >= bank_acc + 0.10


def test_adapted_bank_carries_its_clips_and_its_classifier_learns_them(small_bank, tmp_path) -> None:
    """``nsa adapt`` stores the labelled clips in the adapted bank (through save/load), and the
    bank's default classifier is trained on them, not on the synthetic takes."""
    from nsa.hmm.adapt import adapt_bank_features
    from nsa.hmm.bank import Bank

    X, y, _ = bank_takes(small_bank)
    clips = [(A[::-1].copy(), lab) for A, lab in zip(X, y)]  # "another voice": time-reversed takes
    adapted = adapt_bank_features(small_bank, clips + [(X[0], None)], n_iter=1)
    assert adapted.adaptation is not None and adapted.adaptation.labels == tuple(y)  # unlabelled: not kept
    loaded = Bank.load(adapted.save(tmp_path / "adapted.npz"))
    np.testing.assert_array_equal(loaded.adaptation.frames, adapted.adaptation.frames)
    assert loaded.adaptation.labels == tuple(y)
    Xa, ya, groups = training_clips(loaded)
    assert len(Xa) == len(clips) and all(np.array_equal(a, b) for a, (b, _) in zip(Xa, clips))
    assert groups[0].startswith("adapt:")
    assert Bank.load(small_bank.save(tmp_path / "plain.npz")).adaptation is None


def test_malformed_adaptation_clips_are_refused(small_bank, tmp_path) -> None:
    from nsa.errors import ModelFileError
    from nsa.hmm.bank import AdaptationClips, Bank

    X, y, _ = bank_takes(small_bank)
    bank = Bank(list(small_bank.entries.values()), small_bank.preprocessor, small_bank.features,
                small_bank.sr, small_bank.fps, small_bank.mode, AdaptationClips.from_clips(list(zip(X, y))))
    bad = AdaptationClips(bank.adaptation.frames, bank.adaptation.lengths + 1, bank.adaptation.labels)
    bank = Bank(list(small_bank.entries.values()), small_bank.preprocessor, small_bank.features,
                small_bank.sr, small_bank.fps, small_bank.mode, bad)
    with pytest.raises(ModelFileError, match="adaptation"):
        Bank.load(bank.save(tmp_path / "bad.npz"))


def test_real_voices_a_bank_carrying_one_folds_clips_chooses_the_others(shared_data) -> None:
    """Speaker-disjoint halves of ../shared/data/nonverbal: a bank carrying one half's labelled
    clips (as ``nsa adapt`` leaves it) picks the other half's actions far better than the bank's
    likelihoods do (measured: 81-92 % against 25 %)."""
    from threadpoolctl import threadpool_limits

    from nsa.hmm.bank import AdaptationClips, Bank
    from nsa.hmm.train import default_bank
    from nsa.io.audio import load_audio

    folder = shared_data / "nonverbal"
    with (folder / "manifest.csv").open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["label"] in ACTIONS]
    first = set(sorted({r["speaker"] for r in rows})[::2])
    with threadpool_limits(1):
        bank = default_bank()
        feats = [(bank.audio_features(load_audio(folder / r["file"], bank.sr).samples), r["label"],
                  r["speaker"] in first) for r in rows]
        adapted = Bank(list(bank.entries.values()), bank.preprocessor, bank.features, bank.sr, bank.fps,
                       bank.mode, AdaptationClips.from_clips([(A, lab) for A, lab, a in feats if a]))
        clf = train_bank_classifier(adapted)
        test = [(A, lab) for A, lab, a in feats if not a]
        acc = np.mean([clf.predict(A)[0] == lab for A, lab in test])
        bank_acc = np.mean([bank.classify_action(A)[0] == lab for A, lab in test])
    print(f"other half ({len(test)} clips): classifier of the carried clips {acc:.3f}, bank {bank_acc:.3f}")
    assert acc >= 0.7 and acc >= bank_acc + 0.3


def test_default_classifier_cache_key_names_its_gate(small_bank, monkeypatch) -> None:
    # A cached default classifier trained with another gate (budget, worlds) must not be reused:
    # the key that names its file changes with them, so the first use after a change retrains.
    from nsa.hmm import bank_classifier as bc

    paths = {bc.classifier_path(small_bank)}
    monkeypatch.setattr(bc, "SPEECH_GATE_ALPHA", 0.01)
    paths.add(bc.classifier_path(small_bank))
    monkeypatch.setattr(bc, "SPEECH_GATE_WORLDS", (None,))
    paths.add(bc.classifier_path(small_bank))
    assert len(paths) == 3


def test_default_prefix_gate_trains_once_and_its_key_names_its_budget(small_bank, monkeypatch, tmp_path) -> None:
    # The live speech prefix gate (opt-in) is cached like the default classifier: trained on
    # first use, loaded after, retrained when the file is unusable or when what it was trained
    # with (its budget, nuclei, prefix lengths, the classifier's key) changes.
    from nsa.hmm import bank_classifier as bc
    from nsa.speech_gate import PrefixGate

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    rng = np.random.default_rng(0)
    X = [np.column_stack([rng.gamma(2.0, 1.0, 90), rng.normal(size=(90, 12))]) for _ in range(40)]
    gate = PrefixGate(small_bank.fps, alpha=0.1, min_nuclei=1).fit(X, [i % 4 == 0 for i in range(40)],
                                                                   [f"S{i // 4}" for i in range(40)])
    calls = []
    monkeypatch.setattr(bc, "train_prefix_gate", lambda bank, speakers, n_jobs: calls.append(1) or gate)
    bc.default_prefix_gate(small_bank)
    again = bc.default_prefix_gate(small_bank)
    path = bc.prefix_gate_path(small_bank)
    assert len(calls) == 1 and path.is_file() and path.parent == tmp_path
    assert [g.limit_ for g in again.gates_] == [g.limit_ for g in gate.gates_]
    path.write_bytes(b"not a gate")
    bc.default_prefix_gate(small_bank)
    assert len(calls) == 2
    paths = {path}
    for name, value in (("SPEECH_PREFIX_ALPHA", 0.005), ("SPEECH_PREFIX_MIN_NUCLEI", 2),
                        ("SPEECH_PREFIX_S", (0.6, 0.8)), ("SPEECH_GATE_ALPHA", 0.01)):
        monkeypatch.setattr(bc, name, value)
        paths.add(bc.prefix_gate_path(small_bank))
    assert len(paths) == 5
