"""The speech gate (``nsa.speech_gate``; the default classifier's since session 22): its features
do not move with the level; its conformal limit gates fresh targets at no more than its budget;
laughs that change vowel call by call, among its non-speech, stay ungated; trained on the voice
world, a held-out speaker talking is gated and the same speaker laughing is not, through the
classifier, its file and the default classifier; bad input is a one-line error. The live path's
gate on onset prefixes (``PrefixGate``, opt-in): toy talkers gated on their first prefixes, toy
targets within the budget per prefix length, a prefix that gates keeps gating as the event grows,
an event shorter than a prefix is never asked about it; its file round-trips."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.classify import ActionClassifier
from nsa.errors import InputError, ModelFileError
from nsa.speech_gate import FEATURE_NAMES, PrefixGate, SpeechGate, eligible, find_peaks, speech_features

FPS = 60.0
D = 13
HELD_OUT = 300  # first held-out world speaker (the gate learns 0 .. WORLD_SPEAKERS - 1)


def _event(rng: np.random.Generator, speech: bool) -> np.ndarray:
    """Toy front-end frames: syllable-like energy bumps (nats above the floor) at 3-6 /s for
    1.5-3 s, each with a vowel-like cepstrum: a new one per syllable for speech, one repeated
    (jittered) otherwise; the two overlap (a speaker's few vowels, a caller's drifting one)."""
    T = int(rng.uniform(1.5, 3.0) * FPS)
    rate = rng.uniform(3.0, 6.0)
    t = np.arange(T) / FPS
    centres = np.arange(0.15, T / FPS - 0.1, 1.0 / rate)
    e = np.full(T, 0.5)
    C = np.zeros((T, D - 1))
    own = rng.normal(0, 3, D - 1)
    vowels = rng.normal(0, 3, (3, D - 1))
    for c in centres:
        w = np.exp(-0.5 * ((t - c) / 0.05) ** 2)
        e = np.maximum(e, 0.5 + rng.uniform(4, 7) * w)
        v = vowels[rng.integers(3)] if speech else own + rng.normal(0, rng.uniform(0.3, 2.5), D - 1)
        C += w[:, None] * v
    return np.column_stack([e, C + rng.normal(0, 0.3, C.shape)])


def _toy_set(rng: np.random.Generator, speakers: int) -> tuple[list[np.ndarray], list[bool], list[str]]:
    X, y, g = [], [], []
    for s in range(speakers):
        for speech in (False, False, False, True):
            X.append(_event(rng, speech))
            y.append(speech)
            g.append(f"S{s}")
    return X, y, g


def _varied_laugh(rng: np.random.Generator) -> np.ndarray:
    """Toy frames of a laugh whose calls change vowel as speech's syllables do (a new one of three
    per call) but keep a laugh's timing: calls evenly spaced at 4-5 /s, each softer than the last,
    fading call by call (speech's syllables, ``_event``, are irregular and level)."""
    T = int(rng.uniform(1.5, 3.0) * FPS)
    period = 1.0 / rng.uniform(4.0, 5.0)
    t = np.arange(T) / FPS
    e = np.full(T, 0.5)
    C = np.zeros((T, D - 1))
    vowels = rng.normal(0, 3, (3, D - 1))
    for i, c in enumerate(np.arange(0.15, T / FPS - 0.1, period)):
        w = np.exp(-0.5 * ((t - c) / 0.05) ** 2)
        e = np.maximum(e, 0.5 + 7.0 * 0.85 ** i * w)
        C += w[:, None] * vowels[rng.integers(3)]
    return np.column_stack([e, C + rng.normal(0, 0.3, C.shape)])


def test_varied_laughs_among_the_non_speech_keep_them_ungated(seed: int) -> None:
    # The default gate's non-speech includes worlds whose laughs change vowel from call to call
    # (SPEECH_GATE_WORLDS): trained only on laughs of one vowel, "a new vowel per nucleus" reads as
    # speech and such a laugh is gated; with them among its non-speech the gate must tell speech by
    # what else it is, and a fresh varied laugh is gated near its budget while speech still is.
    rng = np.random.default_rng(seed)
    X, y, g = _toy_set(rng, 30)
    steady = SpeechGate(FPS, alpha=0.05).fit(X, y, g)
    Xv = [_varied_laugh(rng) for _ in range(60)]
    randomised = SpeechGate(FPS, alpha=0.05).fit(X + Xv, y + [False] * len(Xv), g + [f"S{i % 30}" for i in range(60)])
    fresh = [_varied_laugh(rng) for _ in range(60)]
    talking = [_event(rng, True) for _ in range(60)]
    assert steady.feature_key() == randomised.feature_key()
    shared: dict[tuple[tuple[int, ...], bytes], np.ndarray] = {}
    for gate in (steady, randomised):
        _features_once(gate, shared)
    rate = {name: (np.mean([gate.is_speech(A) for A in fresh]), np.mean([gate.is_speech(A) for A in talking]))
            for name, gate in (("steady", steady), ("randomised", randomised))}
    print(f"[gate] varied laughs / speech gated: {rate}")
    assert rate["steady"][0] > 0.3  # the failure the worlds are there for
    assert rate["randomised"][0] <= 0.15 and rate["randomised"][1] >= 0.5


@settings(max_examples=25, deadline=None)
@given(offset=st.floats(-8.0, 8.0), seed=st.integers(0, 2 ** 16))
def test_features_do_not_move_with_the_level(offset: float, seed: int) -> None:
    # A gain is a constant offset of the front end's energy column (2 ln g, whenever the floor
    # tracker sits at its minimum; none when it tracks) and leaves cepstra c1.. alone.
    A = _event(np.random.default_rng(seed), bool(seed % 2))
    B = A.copy()
    B[:, 0] += offset
    np.testing.assert_allclose(speech_features(B, FPS), speech_features(A, FPS), rtol=1e-9, atol=1e-9)


@settings(max_examples=300, deadline=None)
@given(x=st.lists(st.integers(-6, 6) | st.floats(-50, 50, allow_nan=False), max_size=80),
       prominence=st.floats(0.0, 8.0), distance=st.integers(1, 10))
def test_find_peaks_is_scipys(x: list[float], prominence: float, distance: int) -> None:
    # The gate's own peak finder (the default classifier runs it on every event; nsa synth must not
    # import scipy.signal) finds exactly scipy's peaks: plateaus and ties included (the integers).
    from scipy.signal import find_peaks as scipy_find_peaks

    a = np.asarray(x, dtype=float)
    np.testing.assert_array_equal(find_peaks(a, prominence, distance),
                                  scipy_find_peaks(a, prominence=prominence, distance=distance)[0])


@pytest.mark.slow  # ~15 s: five calibrations and their fresh draws, so the rate's spread is small enough to test
def test_conformal_limit_holds_its_budget_on_fresh_targets(seed: int) -> None:
    rng = np.random.default_rng(seed)
    alpha, fresh = 0.1, 300
    rates = []
    for _ in range(5):
        X, y, g = _toy_set(rng, 60)
        gate = SpeechGate(FPS, alpha=alpha).fit(X, y, g)
        targets = [_event(rng, False) for _ in range(fresh)]
        assert all(eligible(speech_features(A, FPS)) for A in targets[:20])  # the limit, not eligibility, decides
        rates.append(np.mean([gate.is_speech(A) for A in targets]))
        speech = np.mean([gate.is_speech(_event(rng, True)) for _ in range(50)])
        assert speech > 0.5, speech  # and it does gate speech
    # 180 calibration targets: over calibrations the expected rate is in (alpha - 1/181, alpha];
    # one calibration's rate spreads by ~sqrt(alpha (1 - alpha) / 180), the fresh draws add theirs.
    sd = np.sqrt(alpha * (1 - alpha) * (1 / 180 + 1 / fresh) / len(rates))
    print(f"[gate] fresh-target gating {np.round(rates, 3)} at alpha {alpha}")
    assert alpha - 1 / 181 - 3 * sd < float(np.mean(rates)) <= alpha + 3 * sd


def test_bad_input_is_a_one_line_error(rng: np.random.Generator) -> None:
    for bad in (np.zeros((2, D)), np.zeros((30, 2)), np.full((30, D), np.nan), np.zeros(30)):
        with pytest.raises(InputError) as e:
            speech_features(bad, FPS)
        assert "\n" not in str(e.value) and "frames" in str(e.value)
    X, y, g = _toy_set(rng, 6)
    with pytest.raises(InputError, match="speech and non-speech"):
        SpeechGate(FPS).fit(X, [False] * len(X), g)
    with pytest.raises(InputError, match="speakers"):
        SpeechGate(FPS).fit(X, y, ["one"] * len(X))
    with pytest.raises(InputError, match="events"):
        SpeechGate(FPS).fit(X, y[:-1], g)
    with pytest.raises(InputError, match="alpha"):
        SpeechGate(FPS, alpha=0.0)
    with pytest.raises(InputError, match="not fitted"):
        SpeechGate(FPS).is_speech(X[0])
    gate = SpeechGate(FPS).fit(*_toy_set(rng, 10))
    arrays, meta = gate.to_record()
    with pytest.raises(ModelFileError, match="version"):
        SpeechGate.from_record({**meta, "version": 0}, arrays)
    with pytest.raises(ModelFileError, match="finite"):
        SpeechGate.from_record(meta, {**arrays, "gate_coef": arrays["gate_coef"][:3]})
    with pytest.raises(ModelFileError, match="malformed"):
        SpeechGate.from_record({k: v for k, v in meta.items() if k != "limit"}, arrays)


@pytest.fixture(scope="module")
def world_gate():
    """The default bank and the speech gate trained on it (the world's events are cached)."""
    from nsa.hmm.bank_classifier import SPEECH_GATE_ALPHA, train_speech_gate
    from nsa.hmm.train import default_bank

    bank = default_bank()
    return bank, train_speech_gate(bank, alpha=SPEECH_GATE_ALPHA)


@pytest.mark.slow  # ~20 s: ten held-out world speakers rendered, two default classifiers fitted
def test_held_out_speaker_talking_is_gated_and_laughing_is_not(world_gate, tmp_path) -> None:
    from nsa.hmm.bank_classifier import (SPEECH, SPEECH_GATE_ALPHA, WORLD_SEED, WORLD_SPEAKERS, train_bank_classifier,
                                         world_clips)

    bank, gate = world_gate
    assert HELD_OUT > WORLD_SPEAKERS and len(gate.mean_) > len(FEATURE_NAMES)
    print(f"[seed] voice world {WORLD_SEED}, speakers {HELD_OUT + 1}-{HELD_OUT + 10}")
    X, y, g = world_clips((SPEECH, "laugh"), bank.sr, bank.fps, bank.features, 10, WORLD_SEED, n_jobs=2,
                          first=HELD_OUT)
    talking = {s: gate.is_speech(A) for A, lab, s in zip(X, y, g) if lab == SPEECH}
    laughing = {s: gate.is_speech(A) for A, lab, s in zip(X, y, g) if lab == "laugh"}
    print(f"[gate] talking gated {sum(talking.values())}/{len(talking)}, "
          f"laughing {sum(laughing.values())}/{len(laughing)}")
    both = [s for s in talking if s in laughing]
    # the default gate: held-out world speech 80 % gated, world-4 laughs 0 %, worlds 5/6/9's 1.7 %
    # (docs/results/classifier_open_set.md "Session 22: O")
    assert sum(talking[s] and not laughing[s] for s in both) >= 7 and sum(laughing.values()) <= 1
    # through the classifier and its file: the gated event is `other`, the laugh is not rejected by the gate
    clf = train_bank_classifier(bank, speech_gate=SPEECH_GATE_ALPHA)
    assert clf is not None and clf.speech_gate_ is not None and clf.speech_gate_.limit_ == gate.limit_  # deterministic
    loaded = ActionClassifier.load(clf.save(tmp_path / "gated.npz"))
    assert loaded.speech_gate_ is not None and loaded.speech_gate_.limit_ == gate.limit_
    s = next(s for s in both if talking[s] and not laughing[s])
    utterance = next(A for A, lab, sp in zip(X, y, g) if lab == SPEECH and sp == s)
    laugh = next(A for A, lab, sp in zip(X, y, g) if lab == "laugh" and sp == s)
    assert loaded.predict(utterance)[0] == "other" and ActionClassifier.load(tmp_path / "gated.npz").predict(
        laugh) == clf.predict(laugh)
    assert train_bank_classifier(bank).predict(utterance)[0] != "other"  # without the gate: an action
    from nsa.hmm.bank_classifier import default_classifier  # the shipped default carries this gate

    shipped = default_classifier(bank)
    assert shipped is not None and shipped.speech_gate_ is not None and shipped.speech_gate_.limit_ == gate.limit_
    assert shipped.predict(utterance)[0] == "other" and shipped.predict(laugh)[0] == clf.predict(laugh)[0] != "other"
    from nsa.live.choose import choose_model  # as replay and live choose: the utterance is not animated

    assert choose_model(bank, utterance, loaded).action == "other"
    assert choose_model(bank, laugh, loaded).action == choose_model(bank, laugh, clf).action != "other"


PREFIXES = (0.4, 0.6, 0.8)


def _features_once(gate: SpeechGate, seen: dict[tuple[tuple[int, ...], bytes], np.ndarray] | None = None) -> None:
    """Each distinct event's features computed once (by content: the same numbers, bit for bit),
    shared through ``seen`` by gates of one ``feature_key``. The prefix gate's sticking check asks
    gated_at of every growing copy of an event, and each asks for the same few prefixes again
    (~2400 feature computations of ~240 distinct prefixes); two gates scored on one set compute
    each event's features twice."""
    seen = {} if seen is None else seen
    compute = gate.features

    def features(A: np.ndarray) -> np.ndarray:
        a = np.ascontiguousarray(A, dtype=float)
        key = (a.shape, hashlib.sha256(a.data).digest())
        if key not in seen:
            seen[key] = compute(A)
        return seen[key]

    gate.features = features  # type: ignore[method-assign]


@pytest.fixture(scope="module")
def toy_gate():
    rng = np.random.default_rng(5)
    print("[seed] toy prefix gate: numpy default_rng(5)")
    gate = PrefixGate(FPS, alpha=0.05, prefixes_s=PREFIXES, min_nuclei=1).fit(*_toy_set(rng, 50))
    for one in gate.gates_:
        _features_once(one)
    return gate, rng


def test_talkers_gated_early_targets_within_budget_and_a_gated_prefix_sticks(toy_gate) -> None:
    gate, rng = toy_gate
    speech = [_event(rng, True) for _ in range(80)]
    targets = [_event(rng, False) for _ in range(300)]
    first = [gate.gated_at(A) for A in speech]
    print(f"[prefix gate] toy speech gated by 0.4/0.6/0.8 s: "
          f"{[float(np.mean([f is not None and f <= p for f in first])) for p in PREFIXES]}")
    assert np.mean([f is not None for f in first]) > 0.5
    assert any(f == 0.4 for f in first)  # some on the first prefix already
    for k, p in enumerate(PREFIXES):  # each prefix length's own limit: at most its budget (+3 sd) of fresh targets
        n = gate.frames(p)
        rate = np.mean([gate.gates_[k].is_speech(A[:n]) for A in targets if len(A) >= n])
        assert rate <= 0.05 + 3 * np.sqrt(0.05 * 0.95 * (1 / 150 + 1 / 300)), (p, rate)
    assert np.mean([gate.gated_at(A) is not None for A in targets]) <= 3 * 0.05  # the union of three budgets
    for A, f in zip(speech, first):  # live, the event grows: before its prefix nothing, from it on the same answer
        if f is None:
            continue
        n = gate.frames(f)
        assert all(gate.gated_at(A[:m]) is None for m in range(3, n, 5))
        assert all(gate.gated_at(A[:m]) == f for m in range(n, len(A) + 1, 7))


def test_an_event_shorter_than_every_prefix_is_never_gated_on_it(toy_gate) -> None:
    gate, rng = toy_gate
    short = [_event(rng, True)[:gate.frames(PREFIXES[0]) - 1] for _ in range(40)]
    assert all(gate.gated_at(A) is None for A in short)


def test_prefix_gate_file_round_trip_and_bad_input(toy_gate, tmp_path) -> None:
    gate, rng = toy_gate
    path = gate.save(tmp_path / "prefix")
    back = PrefixGate.load(path)
    events = [_event(rng, s) for s in (True, False) * 20]
    assert [back.gated_at(A) for A in events] == [gate.gated_at(A) for A in events]
    assert back.prefixes_s == PREFIXES and [g.limit_ for g in back.gates_] == [g.limit_ for g in gate.gates_]
    for bad in (tmp_path / "missing.npz", tmp_path / "other.npz"):
        if bad.name == "other.npz":
            np.savez(bad, x=np.zeros(3))
        with pytest.raises(ModelFileError) as e:
            PrefixGate.load(bad)
        assert "\n" not in str(e.value) and bad.name in str(e.value)
    with pytest.raises(InputError, match="increasing"):
        PrefixGate(FPS, prefixes_s=(0.6, 0.4))
    with pytest.raises(InputError, match="alpha"):
        PrefixGate(FPS, alpha=1.0)
    with pytest.raises(InputError, match="not fitted"):
        PrefixGate(FPS).gated_at(events[0])
