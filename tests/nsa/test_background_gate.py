"""The background gate (nsa.background_gate): the room's background is `other`, a person's sound is not.

Trained once on generated backgrounds (nsa.corpus.backgrounds, seeds 0 and 1) and the voice world
(cached as the default classifier's clips are); the fresh backgrounds here use seed 7 and the fresh
world speakers indices 400 and up, which no training or calibration set holds.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nsa.background_gate import MIN_SPAN_S, BackgroundGate, background_features
from nsa.corpus.backgrounds import KINDS, background
from nsa.errors import InputError, ModelFileError

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))

FRESH_SEED = 7  # training: BACKGROUND_SEED 0 (negatives) and 1 (mixed into targets)
ACTIONS = ("laugh", "cry", "sneeze", "yawn")


@pytest.fixture(scope="module")
def shipped():
    """The default bank, the default classifier and the default background gate (trained once, cached)."""
    from nsa.app.synthesize import bank_and_classifier
    from nsa.hmm.bank_classifier import default_background_gate
    from nsa.hmm.train import default_bank

    bank, clf = bank_and_classifier(default_bank(), default="default")
    return bank, clf, default_background_gate(bank)


def _with(clf, gate):
    """A copy of ``clf`` with ``gate`` attached (the module fixture's classifier stays as it is)."""
    import copy

    return copy.copy(clf).with_background_gate(gate)


def _replay(bank, clf, x: np.ndarray) -> dict:
    """``synthesize_clip`` as ``nsa replay`` runs it (config/live.toml's detector and min_confidence)."""
    from nsa.live.config import LiveConfig
    from nsa.live.replay import synthesize_clip

    cfg = LiveConfig.load()
    return synthesize_clip(bank, x, clf, cfg.bank_weight, cfg.min_confidence, dict(cfg.detect))[1]


def test_bad_frames_are_a_one_line_error_naming_the_field() -> None:
    for A in (np.zeros((2, 13)), np.zeros((10, 5)), np.full((10, 13), np.nan)):
        with pytest.raises(InputError) as e:
            background_features(A, 60.0)
        assert "\n" not in str(e.value) and e.value.field == "frames"


@pytest.mark.slow
@settings(max_examples=25, deadline=None, derandomize=True)
@given(n=st.integers(3, int(MIN_SPAN_S * 60) - 1), seed=st.integers(0, 2 ** 16))
def test_an_event_shorter_than_min_span_is_never_gated(shipped, n: int, seed: int) -> None:
    """Whatever its frames (a stationary hiss at any level, the gate's most background-like input):
    shorter than MIN_SPAN_S, the gate cannot call it background, as the speech gate's eligible."""
    print(f"frames {n} seed {seed}")
    gate = shipped[2]
    rng = np.random.default_rng(seed)
    A = np.column_stack([np.full(n, rng.uniform(0.5, 5.0)), rng.normal(0, 0.05, (n, 12))])
    assert gate.score(A) == float("-inf") and not gate.is_background(A, "cry")
    assert not gate.is_background(A[:2])  # fewer than three frames: no features at all, never gated


@pytest.mark.slow
def test_fresh_generated_backgrounds_are_gated(shipped) -> None:
    """Backgrounds of a seed no training set used, cut as a detector cuts a sound starting (the clip
    from 0.1 s to its end): the default classifier with the gate calls >= 90 % of them `other`, and
    the gate is what does it (without it, most are animated as an action)."""
    from nsa.hmm.bank_classifier import event_span

    bank, clf, gate = shipped
    gated = clf_other = 0
    n = 0
    for kind in KINDS:
        for i in range(8):
            print(f"[seed] background {kind} seed {FRESH_SEED} index {i}")
            A = bank.audio_features(background(kind, FRESH_SEED, i, bank.sr))[6:]
            if len(event_span(A)) < MIN_SPAN_S * bank.fps:
                continue
            n += 1
            gated += _with(clf, gate).predict(A)[0] == "other"
            clf_other += clf.predict(A)[0] == "other"
    print(f"gated {gated} of {n}; the classifier alone calls {clf_other} other")
    assert n >= 30 and gated >= 0.9 * n and clf_other < 0.5 * n


def _mixed_take(index: int, action: str, snr_db: float, seed: int, kind: str = "babble12") -> np.ndarray:
    """World speaker ``index``'s take of ``action`` with bench_noise_events' ``kind`` at ``snr_db``
    under the take's RMS (as the bench's room clips), int16."""
    import bench_noise_events as b

    from nsa.corpus.voice_world import world_take

    x = np.asarray(world_take(index, action, 1, 0, b.SR)[0], dtype=np.float64)
    return b.mix(x, kind, snr_db, [seed, index])


@pytest.mark.slow
def test_a_target_in_babble_at_15_db_snr_is_not_gated(shipped) -> None:
    """A laugh (and a cry, a sneeze, a yawn) of a fresh speaker in a café, 12-talker babble 15 dB
    under it: replayed with the gate, no event is gated as background and the take animates."""
    bank, clf, gate = shipped
    for action in ACTIONS:
        info = _replay(bank, _with(clf, gate), _mixed_take(401, action, 15.0, 3))
        print(action, [(ev["action"], ev["animated"], ev["gated_by"]) for ev in info["events"]])
        assert info["events"] and not any(ev["gated_by"] == "background" for ev in info["events"])
        assert any(ev["animated"] for ev in info["events"])


@pytest.mark.slow
@settings(max_examples=6, deadline=None, derandomize=True)
@given(first=st.integers(500, 5000), snr_db=st.floats(5.0, 35.0), kind=st.sampled_from(["babble12", "babble8",
                                                                                          "pink", "hum50"]))
def test_fresh_world_targets_pass_at_the_conformal_rate(shipped, first: int, snr_db: float, kind: str) -> None:
    """Two fresh speakers' takes of every action, a background at 5-35 dB SNR: the gate's budget is
    0.5 % of an action's targets, so of 8 takes at most one may be gated (P(>= 2 | 0.5 %) < 0.1 %)."""
    from nsa.hmm.bank_classifier import event_span

    print(f"speakers {first}, {first + 1}; {kind} at {snr_db:.1f} dB SNR")
    bank, clf, gate = shipped
    gated = []
    for index in (first, first + 1):
        for action in ACTIONS:
            A = event_span(bank.audio_features(_mixed_take(index, action, snr_db, 9, kind)))
            label = clf.predict(A)[0]
            if label in ACTIONS and gate.is_background(A, label):
                gated.append((index, action))
    assert len(gated) <= 1, gated


@pytest.mark.slow
def test_the_seed_28_clip_replays_with_nothing_animated_under_the_gate(shipped) -> None:
    """Session 30's clip (8-talker babble, -30 dBFS, seed 28): the shipped detector's event, which the
    shipped default animates as a cry, is the background's under the gate: nothing animated."""
    import bench_noise_events as b

    bank, clf, gate = shipped
    x = b.noise_clip("babble8", -30, 28, b.SR)
    before = _replay(bank, clf, x)
    assert any(ev["animated"] for ev in before["events"]), "the shipped default no longer animates it: pick another"
    after = _replay(bank, _with(clf, gate), x)
    assert after["events"] and after["action"] == "none"
    assert all(not ev["animated"] and ev["action"] == "other" and ev["gated_by"] == "background"
               for ev in after["events"])


def test_the_file_round_trip_keeps_the_decision(tmp_path) -> None:
    X, is_bg, groups, labels = _toy(11)
    gate = BackgroundGate(60.0, 0.1).fit(X, is_bg, groups, strata=labels)
    path = gate.save(tmp_path / "gate")
    back = BackgroundGate.load(path)
    assert back.limits_ == gate.limits_ and back.limit_ == gate.limit_
    assert [back.is_background(A, "cry") for A in X] == [gate.is_background(A, "cry") for A in X]
    assert sum(gate.is_background(A, "cry") for A, b in zip(X, is_bg) if b) >= 60  # the toy gate does gate
    # the limit is the one of the action the classifier named (label-conditional), the largest for no label
    s = back.score(X[0])
    back.limits_, back.limit_ = {"cry": s - 1.0, "yawn": s + 1.0}, s + 1.0
    assert back.is_background(X[0], "cry") and not back.is_background(X[0], "yawn")
    assert not back.is_background(X[0]) and not back.is_background(X[0], "laugh")  # no limit of its own: the largest
    with pytest.raises(ModelFileError):
        BackgroundGate.load(tmp_path / "missing")
    path.write_bytes(b"not a gate")
    with pytest.raises(ModelFileError):
        BackgroundGate.load(path)


def test_the_switch_is_read_from_the_config_and_checked(tmp_path) -> None:
    from nsa.live.config import LIVE_CONFIG, LiveConfig

    text = LIVE_CONFIG.read_text()
    assert "background_gate = false" in text  # opt-in (real_voices.md "Session 32: L")
    on = tmp_path / "on.toml"
    on.write_text(text.replace("background_gate = false", "background_gate = true"))
    assert LiveConfig.load(on).background_gate is True and LiveConfig.load().background_gate is False
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("background_gate = false", "background_gate = 1"))
    with pytest.raises(InputError) as e:
        LiveConfig.load(bad)
    assert "\n" not in str(e.value) and "background_gate" in str(e.value)


def test_replay_and_live_attach_the_gate_only_when_asked_and_with_the_default_classifier(monkeypatch) -> None:
    import argparse
    import dataclasses

    from nsa import cli
    from nsa.hmm import bank_classifier as bc
    from nsa.live.config import LiveConfig

    class Clf:
        background_gate_ = None

        def with_background_gate(self, gate):
            self.background_gate_ = gate
            return self

    built = []
    monkeypatch.setattr(bc, "default_background_gate", lambda bank: built.append(bank) or "gate")
    off = LiveConfig.load()
    on = dataclasses.replace(off, background_gate=True)
    args = argparse.Namespace(model=None, detector=None)
    assert cli._with_background_gate(args, None, off, "bank", Clf()).background_gate_ is None and not built
    assert cli._with_background_gate(args, "a profile", on, "bank", Clf()).background_gate_ is None
    assert cli._with_background_gate(argparse.Namespace(model=None, detector="c.npz"), None, on, "bank",
                                     Clf()).background_gate_ is None
    assert cli._with_background_gate(args, None, on, "bank", None) is None  # no classifier: nothing to gate
    assert cli._with_background_gate(args, None, on, "bank", Clf()).background_gate_ == "gate" and built == ["bank"]


@pytest.mark.parametrize("on, profile, detector, attached", [(False, None, None, False), (True, None, None, True),
                                                             (True, "a profile", None, False),
                                                             (True, None, "c.npz", False)])
def test_nsa_synth_attaches_the_gate_as_replay_does(monkeypatch, tmp_path, on, profile, detector, attached) -> None:
    """``nsa synth``'s events path (``_per_event``) chooses as replay does: with the key on and the
    default classifier (no profile, no --detector) the background gate is attached, else not."""
    import dataclasses
    from types import SimpleNamespace

    from nsa.app import synthesize as syn
    from nsa.hmm import bank_classifier as bc
    from nsa.live import replay
    from nsa.live.config import LiveConfig

    class Clf:
        background_gate_ = None

        def with_background_gate(self, gate):
            self.background_gate_ = gate
            return self

    cfg = dataclasses.replace(LiveConfig.load(), background_gate=on)
    monkeypatch.setattr(LiveConfig, "load", classmethod(lambda cls, *a, **k: cfg))
    monkeypatch.setattr(bc, "default_background_gate", lambda bank: "gate")
    monkeypatch.setattr(syn, "bank_and_classifier", lambda bank, *a, **k: (bank, Clf()))
    monkeypatch.setattr(syn, "_write", lambda *a, **k: None)
    used = []

    def fake_clip(bank, samples, classifier, **kw):
        used.append(classifier.background_gate_)
        return np.zeros((6, 30, 3)), {"model": None, "action": "none", "confidence": 0.0, "capped_frames": 0,
                                      "events": [], "models": [], "blend": {}, "ood_fallback_fraction": 0.5}

    monkeypatch.setattr(replay, "synthesize_clip", fake_clip)
    prof = None if profile is None else SimpleNamespace(classifier=Clf(), detector_settings=lambda d: d)
    syn._per_event(SimpleNamespace(fps=60.0), np.zeros(480), tmp_path / "o.c3d", "markers", detector, prof)
    assert used == ["gate" if attached else None]


def _toy(seed: int, n: int = 240):
    rng = np.random.default_rng(seed)
    print(f"[seed] toy background gate events: numpy default_rng({seed})")
    X, is_bg, groups, labels = [], [], [], []
    for i in range(n):
        T = int(rng.integers(40, 200))
        bg = i % 2 == 0
        e = np.full(T, 2.0) + rng.normal(0, 0.05, T) if bg else np.abs(np.sin(np.linspace(0, 3, T))) * 4.0
        X.append(np.column_stack([e, rng.normal(0, 0.3 if bg else 1.0, (T, 12))]))
        is_bg.append(bg)
        groups.append(f"G{i % 6}")
        labels.append("background" if bg else ACTIONS[i % 4])
    return X, is_bg, groups, labels


def test_the_feature_cache_gives_the_same_gate_and_is_read(monkeypatch, tmp_path) -> None:
    """A gate fitted with the features file (events seen before: read, not computed) is the gate
    fitted without it, bit for bit; a new event set adds only its own events' features."""
    import nsa.background_gate as bgm
    import nsa.speech_gate as sg
    from nsa.hmm.bank_classifier import fit_with_feature_cache, gate_features_path
    from nsa.hmm.takes import features_config

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    monkeypatch.setattr(sg, "_FEATURE_MEMO", {})
    X, is_bg, groups, labels = _toy(11)
    plain = BackgroundGate(60.0, 0.1).fit(X, is_bg, groups, strata=labels)
    monkeypatch.setattr(sg, "_FEATURE_MEMO", {})
    first = fit_with_feature_cache(BackgroundGate(60.0, 0.1), X, is_bg, groups, labels, features_config())
    assert gate_features_path(first, features_config()).is_file()
    monkeypatch.setattr(sg, "_FEATURE_MEMO", {})  # a new process: only the file knows them
    computed = []
    real = bgm.background_features
    monkeypatch.setattr(bgm, "background_features", lambda A, fps: computed.append(len(A)) or real(A, fps))
    X2, y2, g2, l2 = _toy(12, 24)  # a new bank's own takes beside the known events
    again = fit_with_feature_cache(BackgroundGate(60.0, 0.1), X + X2, is_bg + y2, groups + g2, labels + l2,
                                   features_config())
    assert len(computed) == len(X2)  # only the new events' features were computed
    monkeypatch.setattr(sg, "_FEATURE_MEMO", {})
    fresh = BackgroundGate(60.0, 0.1).fit(X + X2, is_bg + y2, groups + g2, strata=labels + l2)
    for a, b in ((first, plain), (again, fresh)):
        assert a.limits_ == b.limits_ and a.limit_ == b.limit_ and np.array_equal(a.coef_, b.coef_)
        assert a.intercept_ == b.intercept_ and np.array_equal(a.mean_, b.mean_)


def test_the_feature_file_is_keyed_by_every_version_its_features_read(monkeypatch, tmp_path) -> None:
    """The gate's features include the speech gate's and the classifier's event features: a change of
    either version (or the gate's) is another file, never stale features read for a rebuilt gate."""
    import nsa.hmm.bank_classifier as bc
    from nsa.hmm.takes import features_config

    monkeypatch.setenv("NSA_CACHE", str(tmp_path))
    gate = BackgroundGate(60.0)
    base = bc.gate_features_path(gate, features_config())
    for name in ("SPEECH_GATE_VERSION", "CLIP_FEATURES_VERSION"):
        with monkeypatch.context() as m:
            m.setattr(bc, name, getattr(bc, name) + 1)
            assert bc.gate_features_path(gate, features_config()) != base, name
    with monkeypatch.context() as m:
        m.setattr(BackgroundGate, "VERSION", BackgroundGate.VERSION + 1)
        assert bc.gate_features_path(gate, features_config()) != base
    assert bc.gate_features_path(BackgroundGate(60.0), features_config()) == base


@settings(max_examples=40, deadline=None, derandomize=True)
@given(lengths=st.lists(st.integers(3, 400), min_size=1, max_size=30))
def test_each_target_keeps_its_place_and_gains_at_most_one_onset_prefix(lengths: list[int]) -> None:
    """The gate's targets (one_onset_prefix): every event as it was, in order, then one prefix per
    event that is longer than some prefix length, of one of those lengths, with its label and group:
    never two prefixes of one event, never a prefix of an event too short for any."""
    from nsa.hmm.bank_classifier import BACKGROUND_PREFIX_S, one_onset_prefix

    print(f"event lengths {lengths}")
    X = [np.column_stack([np.arange(n, dtype=float) + 1000 * i, np.zeros((n, 2))]) for i, n in enumerate(lengths)]
    Xo, yo, go = one_onset_prefix(X, [f"a{i}" for i in range(len(X))], [f"g{i}" for i in range(len(X))], 60.0)
    assert all(a is b for a, b in zip(Xo, X)) and yo[:len(X)] == [f"a{i}" for i in range(len(X))]
    allowed = {max(3, int(round(s * 60.0))) for s in BACKGROUND_PREFIX_S}
    owners = [int(P[0, 0] // 1000) for P in Xo[len(X):]]
    assert len(set(owners)) == len(owners)  # one prefix per event at most
    for P, lab, grp, i in zip(Xo[len(X):], yo[len(X):], go[len(X):], owners):
        assert len(P) in allowed and len(P) < lengths[i] and np.array_equal(P, X[i][:len(P)])
        assert lab == f"a{i}" and grp == f"g{i}"
    assert sorted(owners) == [i for i, n in enumerate(lengths) if n > min(allowed)]


def test_features_on_two_cores_are_the_one_core_features(monkeypatch) -> None:
    """The cold build computes the missing event features in chunks over the cores: the same numbers,
    in the events' order, as one process computes."""
    import nsa.hmm.bank_classifier as bc

    monkeypatch.setattr(bc, "FEATURE_CHUNK", 7)
    X = _toy(13, 30)[0]
    gate = BackgroundGate(60.0)
    two = bc._features_on_cores(gate, X, 2)
    one = [background_features(np.asarray(A, dtype=float), 60.0) for A in X]
    assert len(two) == len(one) and all(np.array_equal(a, b) for a, b in zip(two, one))


def test_a_generated_background_is_made_at_16_khz_and_resampled(monkeypatch) -> None:
    """Backgrounds are generated (and through the channel) at GEN_SR, under the front end's band
    (100-3800 Hz), then resampled: a 48 kHz clip holds next to nothing above 8 kHz, and the same
    (kind, seed, index) gives the same clip."""
    from nsa.corpus.backgrounds import GEN_SR

    assert GEN_SR == 16000
    checked = 0
    for kind in KINDS:
        for i in range(2):
            x = background(kind, 5, i, 48000)
            assert np.array_equal(x, background(kind, 5, i, 48000))
            y = x[int(0.35 * 48000):]
            if np.sqrt(np.mean(y ** 2)) < 10 ** (-50 / 20):  # int16 steps are white: too quiet to tell
                continue
            P = np.abs(np.fft.rfft(y)) ** 2
            f = np.fft.rfftfreq(len(y), 1 / 48000)
            ratio = P[f > 8500].sum() / P[(f > 100) & (f < 3800)].sum()
            print(kind, i, f"above 8.5 kHz / in band {ratio:.2e}")
            assert ratio < 1e-3
            checked += 1
    assert checked >= 5
