"""The live hedge (config/live.toml ``[select] hedge_confidence``, ``hedge_max_s``,
``hedge_temperature``): before an event's first committed choice, a decision that is not
confident enough, on less than ``hedge_max_s`` of the event, shows the actions' onset gestures
mixed by the (tempered) posterior instead of one action; a confident one commits at once; the
hedge changes what moves, never when (docs/results/live_real_voices.md "Session 25: L")."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.special import logsumexp

import nsa.live.pipeline as pipeline
from nsa.errors import InputError
from nsa.live.config import LiveConfig
from nsa.live.pipeline import HEDGE, LivePipeline, hedge_weights
from nsa.live.sources import ArraySource

SR = 48000
FLAT = {"laugh": 0.4, "cry": 0.2, "sneeze": 0.25, "yawn": 0.15}   # animated (>= min_confidence), unsure
SURE = {"laugh": 0.97, "cry": 0.01, "sneeze": 0.01, "yawn": 0.01}


def forced(monkeypatch: pytest.MonkeyPatch, probs_at) -> None:
    """The pipeline's decisions with the posterior ``probs_at(n_frames)``; the bank's own scoring
    still ranks each action's models (``Choice.best``)."""
    real = pipeline.choose_model

    def choose(bank, A, classifier=None, weight=1.0, *args, **kwargs):
        c = real(bank, A, classifier, weight, *args, **kwargs)
        probs = dict(probs_at(len(A)))
        action = max(probs, key=probs.__getitem__)
        return dataclasses.replace(c, action=action, model=dict(c.best)[action], confidence=probs[action],
                                   probs=probs)

    monkeypatch.setattr(pipeline, "choose_model", choose)


def run(bank, retarget, rig, audio, cfg, caps=None):
    from nsa.cli import build_gate

    gate, clock = build_gate("mock", rig)
    frames: list[tuple[np.ndarray, np.ndarray]] = []
    pipe = LivePipeline(bank, retarget, gate, config=cfg, frame_clock=clock, caps=caps,
                        observer=lambda t, a, out, sent, ev: frames.append((a.copy(), out.copy())))
    res = pipe.run(ArraySource(audio, SR))
    A = np.array([f[0] for f in frames])
    out = np.array([f[1] for f in frames])
    return res.to_json()["events"], A, out, pipe


@pytest.fixture(scope="module")
def event_audio(make_bursts) -> np.ndarray:
    rng = np.random.default_rng(7)
    return np.concatenate([np.zeros(SR // 2, np.float32), make_bursts(rng, 12, 0.16, 0.06),  # one ~2.6 s event
                           np.zeros(SR, np.float32)])


def cfg_with(**kw) -> LiveConfig:
    return LiveConfig.load(idle=False, **kw)


def test_a_confident_posterior_commits_at_once(tiny_bank, tiny_retarget, rig, event_audio, monkeypatch) -> None:
    forced(monkeypatch, lambda n: SURE)
    events, _, _, _ = run(tiny_bank, tiny_retarget, rig, event_audio, cfg_with(hedge_confidence=0.9))
    ch = events[0]["choices"]
    print("hedged:", [c["hedged"] for c in ch])
    assert not any(c["hedged"] for c in ch)
    assert events[0]["synthesis"] == "avhmm+" and events[0]["action"] == "laugh"


def test_an_unsure_posterior_hedges_until_hedge_max_s_then_commits(tiny_bank, tiny_retarget, rig, event_audio,
                                                                   monkeypatch) -> None:
    forced(monkeypatch, lambda n: FLAT)
    cfg = cfg_with(hedge_confidence=0.9, hedge_max_s=0.7)
    events, _, _, pipe = run(tiny_bank, tiny_retarget, rig, event_audio, cfg)
    ev = events[0]
    ages = [(round(c["at_s"] - ev["onset_s"], 3), c["hedged"]) for c in ev["choices"]]
    print("choices (age s, hedged):", ages)
    assert all(h == (age < 0.7 - 1e-9) for age, h in ages)   # hedged exactly below hedge_max_s ...
    assert sum(h for _, h in ages) >= 3 and not ages[-1][1]    # ... then committed, for good
    assert ev["synthesis"] == "avhmm+" and ev["model"] is not None
    # an event that ends before it commits says so
    short = cfg_with(hedge_confidence=0.9, hedge_max_s=30.0)
    events, _, _, _ = run(tiny_bank, tiny_retarget, rig, event_audio, short)
    assert events[0]["synthesis"] == HEDGE and all(c["hedged"] for c in events[0]["choices"])


def test_hedge_confidence_one_hedges_even_a_certain_decision(tiny_bank, tiny_retarget, rig, event_audio,
                                                             monkeypatch) -> None:
    forced(monkeypatch, lambda n: {"laugh": 1.0, "cry": 0.0, "sneeze": 0.0, "yawn": 0.0})
    events, _, _, _ = run(tiny_bank, tiny_retarget, rig, event_audio, cfg_with(hedge_confidence=1.0, hedge_max_s=0.5))
    ev = events[0]
    assert [c["hedged"] for c in ev["choices"]] == [c["at_s"] - ev["onset_s"] < 0.5 - 1e-9 for c in ev["choices"]]


def reference_gesture(bank, retarget, model: str, A: np.ndarray) -> np.ndarray:
    """Batch forward filter of ``model``'s audio HMM over ``A`` -> the posterior mean of its
    states' visual means, retargeted (T, servos): the onset gesture computed offline."""
    m = bank.model(model)
    ls, lt = m.log_params()
    lf = m.audio_log_frameprob(A)
    poses = retarget.markers_to_servos(np.asarray(bank.preprocessor.inverse(m.means_)))
    alpha = ls + lf[0]
    out = []
    for t in range(len(A)):
        if t:
            alpha = logsumexp(alpha[:, None] + lt, axis=0) + lf[t]
        alpha = alpha - logsumexp(alpha)
        out.append(np.exp(alpha) @ poses)
    return np.array(out)


def test_the_hedge_streams_the_posterior_mean_of_the_actions_gestures(tiny_bank, tiny_retarget, rig, event_audio,
                                                                       monkeypatch) -> None:
    """Between decisions the face is the mixture the decision names (its ``mixture``: each
    action's best model, weighted by the tempered posterior), each gesture the batch forward
    filter of its model over the event from the onset."""
    forced(monkeypatch, lambda n: FLAT)
    temp = 2.0
    cfg = cfg_with(hedge_confidence=0.9, hedge_max_s=0.9, hedge_temperature=temp)
    events, A, out, pipe = run(tiny_bank, tiny_retarget, rig, event_audio, cfg)
    ev = events[0]
    fps = pipe.fps
    on = int(round(ev["onset_s"] * fps))
    ch = ev["choices"]
    at = [int(round(c["applied_at_s"] * fps)) - 1 for c in ch]   # the frame a choice is applied on
    w = hedge_weights(list(FLAT.values()), temp)
    checked, prev = 0, None
    for k, c in enumerate(ch):
        if not c["hedged"]:
            break
        mix = c["mixture"]
        assert np.allclose(sorted(mix.values()), sorted(w))
        assert sorted(tiny_bank.entries[m].action for m in mix) == sorted(FLAT)
        # a changed mixture (or the first) is cross-faded in first (its last blend frame is the target)
        start = at[k] + (0 if mix == prev else int(round((cfg.blend_gesture_s if prev is None else
                                                           cfg.blend_switch_s) * fps)) - 1)
        end = at[k + 1]
        ref = sum(wi * reference_gesture(tiny_bank, tiny_retarget, m, A[on:end]) for m, wi in mix.items())
        np.testing.assert_allclose(out[start:end], ref[start - on:], atol=1e-9)
        for m in mix:   # a mixture, not any one action's gesture
            solo = reference_gesture(tiny_bank, tiny_retarget, m, A[on:end])[start - on:]
            assert np.abs(solo - out[start:end]).max() > 1e-4
        checked += end - start
        prev = mix
    print(f"{checked} hedge frames equal the offline mixture; weights {np.round(w, 3).tolist()}")
    assert checked >= 20


@pytest.mark.parametrize("switch", ["new mixture", "commit"])
def test_switches_in_and_out_of_the_hedge_are_cross_faded(tiny_bank, tiny_retarget, rig, event_audio,
                                                          monkeypatch, switch) -> None:
    """No jump at a change of mixture or at the commit: the first switch of either kind moves
    the face a smoothstep fraction of the way to the new motion, where the same run without the
    cross-fade jumps (at the commit by more than a servo's velocity cap allows); and through the
    CLI's caps no step is larger than the cap."""
    from nsa.motion.plan import Caps

    if switch == "new mixture":   # the posterior changes at the first revision; commits at 0.9 s
        forced(monkeypatch, lambda n: FLAT if n < 20 else {"laugh": 0.05, "cry": 0.05, "sneeze": 0.05, "yawn": 0.85})
        cfg = cfg_with(hedge_confidence=0.9, hedge_max_s=0.9)
    else:                         # the provisional choice hedges, the first_s one commits
        forced(monkeypatch, lambda n: FLAT)
        cfg = cfg_with(hedge_confidence=0.9, hedge_max_s=0.1)
    events, _, out, pipe = run(tiny_bank, tiny_retarget, rig, event_audio, cfg)
    _, _, sharp, _ = run(tiny_bank, tiny_retarget, rig, event_audio, dataclasses.replace(cfg, blend_switch_s=0.0))
    ch = events[0]["choices"]
    k = int(round(ch[1]["applied_at_s"] * pipe.fps)) - 1        # the second choice's frame: the switch
    assert ch[0]["hedged"] and ch[1]["hedged"] == (switch == "new mixture")
    assert ch[0].get("mixture") != ch[1].get("mixture")
    np.testing.assert_array_equal(out[:k], sharp[:k])            # the same run up to the switch
    jump = np.abs(sharp[k] - sharp[k - 1])
    step = np.abs(out[k] - out[k - 1])
    cap = np.array([s.max_speed for s in rig.servos]) / pipe.fps
    x = 1.0 / round(cfg.blend_switch_s * pipe.fps)
    print(f"{switch} at frame {k}: jump without the cross-fade {jump.max():.4f} rad "
          f"({(jump / cap).max():.2f} x cap), with it {step.max():.5f} rad")
    # going straight to the new motion: over a velocity cap at the commit, a visible step at a new mixture
    assert (jump > cap).any() if switch == "commit" else jump.max() > 0.005
    np.testing.assert_allclose(step, x * x * (3 - 2 * x) * jump, atol=1e-12)
    _, _, capped, _ = run(tiny_bank, tiny_retarget, rig, event_audio, cfg, caps=Caps.from_servos(rig.servos))
    assert (np.abs(np.diff(capped, axis=0)) <= cap + 1e-9).all()


def test_the_hedge_does_not_change_when_the_face_first_moves(tiny_bank, tiny_retarget, rig, event_audio,
                                                             monkeypatch) -> None:
    forced(monkeypatch, lambda n: FLAT)
    moved = {}
    for tau in (0.0, 0.9):
        _, _, out, _ = run(tiny_bank, tiny_retarget, rig, event_audio, cfg_with(hedge_confidence=tau))
        moved[tau] = int(np.flatnonzero(np.abs(out - out[0]).max(axis=1) > 1e-6)[0])
    print("first moving frame, shipped / hedge:", moved)
    assert moved[0.0] == moved[0.9]


def test_hedge_off_is_the_shipped_path(tiny_bank, tiny_retarget, rig, event_audio) -> None:
    cfg = LiveConfig.load()
    assert cfg.hedge_confidence == 0.0
    events, _, _, _ = run(tiny_bank, tiny_retarget, rig, event_audio, cfg)
    assert events and all("hedged" not in c for e in events for c in e["choices"])


def test_hedge_keys_are_checked(tmp_path) -> None:
    from nsa.live.config import LIVE_CONFIG

    text = LIVE_CONFIG.read_text()
    good = tmp_path / "live.toml"
    good.write_text(text.replace("[select]\n", "[select]\nhedge_confidence = 1.0\nhedge_max_s = 0.8\n"
                                 "hedge_temperature = 3.0\n"))
    cfg = LiveConfig.load(good)
    assert (cfg.hedge_confidence, cfg.hedge_max_s, cfg.hedge_temperature) == (1.0, 0.8, 3.0)
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[select]\n", "[select]\nhedge_temperature = 0.0\n"))
    with pytest.raises(InputError, match="hedge_temperature"):
        LiveConfig.load(bad)


def test_hedge_weights_temper_the_posterior() -> None:
    p = [0.9, 0.05, 0.05, 0.0]
    assert np.allclose(hedge_weights(p, 1.0), p)
    w = hedge_weights(p, 4.0)
    assert np.isclose(w.sum(), 1.0) and w[0] < 0.9 and w[1] > 0.05 and w[3] == 0.0
    assert np.allclose(hedge_weights([0.0, 0.0], 2.0), [0.5, 0.5])
