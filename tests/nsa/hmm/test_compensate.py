"""Model-side compensation for a room (``nsa.hmm.compensate``): the feature-domain room model
recovers a known room, the condition is chosen by likelihood, the compensated synthesis follows
the clean motion better in a room, no compensation is bit for bit the uncompensated path, and
bad options are refused in one line.

A synthetic voice with known motion: bursts of noise through one of three formant filters (the
"vowels") separated by pauses, over a -60 dB noise floor; the visual parameters are the burst's
envelope (the mouth opens with the voice and rests in the pauses) and which vowel it is. The room
is an exponentially decaying noise impulse response of a known RT60."""

from __future__ import annotations

import dataclasses
import types

import numpy as np
import pytest
from scipy.signal import fftconvolve, lfilter

from nsa.errors import InputError
from nsa.features import MfccConfig, mfcc
from nsa.hmm.avhmm import AVHMM
from nsa.hmm.compensate import (CALIBRATION_RT60, BlindGate, Compensation, Condition, band_powers, blind_rt60,
                                choose_condition, compensate_audio, compensate_model, exemplar_loglik,
                                neighbourhood)
from nsa.hmm.synth import Synthesizer, options_for

SR, FPS = 16000, 60
HOP = SR // FPS
FORMANTS = ((500, 1500), (800, 1200), (300, 2300))
TRUE_RT60 = 0.6
WORLD_SEED = 20261216


def _resonator(f: float, bw: float = 120.0) -> tuple[list[float], list[float]]:
    r = np.exp(-np.pi * bw / SR)
    return [1.0 - r], [1.0, -2 * r * np.cos(2 * np.pi * f / SR), r * r]


def voice_take(rng: np.random.Generator, seconds: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """(samples, visual (frames, 2)): bursts and pauses; visual = envelope, vowel index - 1."""
    n = int(seconds * SR)
    x = np.zeros(n)
    env = np.zeros(n)
    vowel = np.zeros(n)
    t = int(rng.uniform(0.2, 0.4) * SR)
    while t < n - SR // 5:
        length = int(rng.uniform(0.15, 0.4) * SR)
        k = int(rng.integers(len(FORMANTS)))
        src = rng.normal(size=length)
        y = sum(lfilter(*_resonator(f), src) for f in FORMANTS[k])
        ramp = np.minimum(1.0, np.minimum(np.arange(length), np.arange(length)[::-1]) / (0.02 * SR))
        seg = slice(t, min(n, t + length))
        x[seg] = (0.1 * y * ramp)[: seg.stop - seg.start]
        env[seg] = ramp[: seg.stop - seg.start]
        vowel[seg] = k - 1.0
        t += length + int(rng.uniform(0.15, 0.5) * SR)
    x += 1e-3 * rng.normal(size=n)  # the floor
    frames = n // HOP
    V = np.stack([env[: frames * HOP].reshape(frames, HOP).mean(1),
                  vowel[: frames * HOP].reshape(frames, HOP).mean(1)], axis=1)
    return x, V


def room(rng: np.random.Generator, rt60: float) -> np.ndarray:
    t = np.arange(int(1.2 * rt60 * SR)) / SR
    h = rng.normal(size=len(t)) * np.exp(-3.0 * np.log(10.0) * t / rt60)  # amplitude: 60 dB in rt60
    h[0] = 3.0  # the direct sound
    return h / np.sqrt(np.sum(h * h))


@pytest.fixture(scope="module")
def world():
    print(f"[seed] synthetic voice and room: {WORLD_SEED}")
    rng = np.random.default_rng(WORLD_SEED)
    cfg = MfccConfig()
    train = [voice_take(rng) for _ in range(6)]
    feats = [mfcc(x, SR, FPS, len(V), cfg) for x, V in train]
    model = AVHMM(n_states=4, n_iter=10, n_restarts=1, random_state=0).fit([V for _, V in train], feats)
    x, V = voice_take(rng)
    wet = fftconvolve(x, room(rng, TRUE_RT60))[: len(x)]
    return {"cfg": cfg, "model": model, "V": V, "dry": mfcc(x, SR, FPS, len(V), cfg),
            "wet": mfcc(wet, SR, FPS, len(V), cfg), "train": feats}


def test_features_round_trip_through_band_powers(world):
    """The reconstruction is exact where it matters: band powers back to features give the stored
    features (the compensation adds only the change a condition makes)."""
    cfg, A = world["cfg"], world["train"][0]
    P = band_powers(A, cfg)
    np.testing.assert_allclose(np.log(P.sum(1)), A[:, 0], atol=1e-9)
    assert compensate_audio(A, [len(A)], Condition(), cfg, FPS) is A


def test_room_model_recovers_the_rt60(world):
    """Compensating the dry take's features for a room brings them nearest the reverberant take's
    at the true RT60 (of 0.3 / 0.45 / 0.6 / 0.8 / 1.2 s), and much nearer than doing nothing."""
    cfg, dry, wet = world["cfg"], world["dry"], world["wet"]
    sd = dry.std(0) + 1e-9

    def dist(A: np.ndarray) -> float:
        return float(np.sqrt((((A - wet) / sd) ** 2).mean()))

    grid = (0.3, 0.45, 0.6, 0.8, 1.2)
    d = {rt: dist(compensate_audio(dry, [len(dry)], Condition(rt), cfg, FPS)) for rt in grid}
    print("distance to the room copy: none %.3f," % dist(dry), {k: round(v, 3) for k, v in d.items()})
    assert min(d, key=d.__getitem__) in (0.45, 0.6, 0.8)
    assert d[TRUE_RT60] < 0.7 * dist(dry)


def test_condition_is_chosen_by_likelihood(world):
    """The room take's condition is a room (0.45-0.8 s of the grid); a training take of the model
    itself (its own exemplars: distance 0) is left uncompensated."""
    cfg, model = world["cfg"], world["model"]
    opts = options_for("avhmm+")
    grid = Compensation(rt60_grid=(0.3, 0.45, 0.6, 0.8))
    cond, _, info = choose_condition(model, world["wet"], grid, cfg, FPS, opts)
    print("room take:", [(c["rt60_s"], round(c["loglik_per_frame"], 2)) for c in info["candidates"]])
    assert 0.45 <= cond.rt60 <= 0.8
    own, _, _ = choose_condition(model, world["train"][1], grid, cfg, FPS, opts)
    assert own.clean


def test_compensated_synthesis_follows_the_clean_motion_in_a_room(world):
    """In the room, the face synthesised from compensated exemplars is nearer the true motion than
    the uncompensated one, most of all in the pauses (where the tails are read as voice)."""
    cfg, model, V = world["cfg"], world["model"], world["V"]
    opts = dataclasses.replace(options_for("avhmm+"), detail=False, gv=False, head=False)
    plain = Synthesizer(model, None, opts).synthesize_params(world["wet"])
    comp_model = compensate_model(model, Condition(TRUE_RT60), cfg, FPS)
    comp = Synthesizer(comp_model, None, opts).synthesize_params(world["wet"])
    pause = V[:, 0] < 0.05
    err = {name: (float(np.sqrt(((X - V) ** 2).mean())), float(np.sqrt(((X[pause] - V[pause]) ** 2).mean())))
           for name, X in (("uncompensated", plain), ("compensated", comp))}
    print("RMS error against the true motion (all frames, pauses):", err)
    assert err["compensated"][0] < err["uncompensated"][0]
    assert err["compensated"][1] < err["uncompensated"][1]


def test_compensated_model_keeps_the_visual_side_and_stays_valid(world):
    cfg, model = world["cfg"], world["model"]
    out = compensate_model(model, Condition(0.5), cfg, FPS)
    out.validate()
    assert out.train_visual_ is model.train_visual_ and out.means_ is model.means_
    assert not np.array_equal(out.train_audio_, model.train_audio_)
    assert compensate_model(model, Condition(), cfg, FPS) is model
    # the stored model is untouched
    assert np.array_equal(model.train_audio_, np.concatenate(world["train"]))


def test_exemplar_loglik_prefers_the_matching_exemplars(rng):
    X = rng.normal(size=(50, 4))
    assert exemplar_loglik(X, X) > exemplar_loglik(X, X + 0.5)


@pytest.mark.parametrize("make, field", [
    (lambda: Compensation.parse("echo"), "compensation"),
    (lambda: Compensation(rt60_grid=(0.0, 0.5)), "rt60_grid"),
    (lambda: Compensation(rt60_grid=(float("nan"),)), "rt60_grid"),
    (lambda: Compensation(rt60_grid=(), noise_grid_db=()), "compensation"),
    (lambda: Compensation(blind="oracle"), "blind"),
])
def test_bad_options_are_refused_in_one_line(make, field):
    with pytest.raises(InputError) as e:
        make()
    assert e.value.field == field and "\n" not in str(e.value)


def test_the_cli_offers_every_named_grid():
    from nsa.cli import COMPENSATIONS

    assert tuple(Compensation.grids()) == COMPENSATIONS


def test_a_noise_level_needs_the_noise_spectrum(world):
    with pytest.raises(InputError, match="noise spectrum"):
        compensate_audio(world["dry"], [len(world["dry"])], Condition(0.0, 10.0), world["cfg"], FPS)


def test_blind_rt60_grows_with_the_room(world, rng):
    """The free-decay estimate from the signal alone orders rooms: the dry take's < a 0.4 s
    room's < a 0.9 s room's, which is above every dry training take's."""
    cfg = world["cfg"]
    x, V = voice_take(rng)
    est = {rt: blind_rt60(mfcc(fftconvolve(x, room(rng, rt))[: len(x)] if rt else x, SR, FPS, len(V), cfg),
                          cfg, FPS) for rt in (0.0, 0.4, 0.9)}
    train = [blind_rt60(A, cfg, FPS) for A in world["train"]]
    print("blind RT60 by room:", {k: round(v, 3) for k, v in est.items()}, "training takes:", np.round(train, 3))
    assert est[0.0] < est[0.4] < est[0.9]
    assert est[0.9] > np.nanmax(train)  # a take without a free decay has none (NaN)


@pytest.fixture(scope="module")
def gate(world):
    """The gate of 40 dry training takes of the synthetic voice (the null needs more than the
    model's six; only the takes' audio is read)."""
    rng = np.random.default_rng(WORLD_SEED + 1)
    feats = []
    for _ in range(40):
        x, V = voice_take(rng)
        feats.append(mfcc(x, SR, FPS, len(V), world["cfg"]))
    takes = types.SimpleNamespace(train_audio_=np.concatenate(feats), lengths_=np.array([len(A) for A in feats]))
    return BlindGate.of_models([takes], world["cfg"], FPS)


def test_blind_gate_leaves_dry_takes_alone_and_finds_rooms_and_noise(world, gate, rng):
    """Against the null of dry training takes (a room only above their 95th percentile), of 20
    held-out dry takes at most 3 get a room and at most 3 a noise (nominal 1 each); the same takes in a
    0.6 s room get one in >= 18 of 20, each within 0.3-1.2 s and with no noise; under loud noise,
    a noise in >= 18 of 20."""
    cfg = world["cfg"]
    print(gate)
    assert [r for r, _ in gate.calibration] == [0.0, *CALIBRATION_RT60]
    got: dict[str, list[Condition]] = {"dry": [], "room": [], "noisy": []}
    for _ in range(20):
        x, V = voice_take(rng)
        copies = {"dry": x, "room": fftconvolve(x, room(rng, TRUE_RT60))[: len(x)],
                  "noisy": x + 0.02 * rng.normal(size=len(x))}
        for name, y in copies.items():
            got[name].append(gate.condition(mfcc(y, SR, FPS, len(V), cfg), cfg, FPS)[0])
    print({k: [(round(c.rt60, 2), c.noise_db and round(c.noise_db, 1)) for c in v] for k, v in got.items()})
    assert sum(c.rt60 > 0 for c in got["dry"]) <= 3 and sum(c.noise_db is not None for c in got["dry"]) <= 3
    assert sum(0.3 <= c.rt60 <= 1.2 and c.noise_db is None for c in got["room"]) >= 18
    assert sum(c.noise_db is not None and c.noise_db > 0 for c in got["noisy"]) >= 18


def test_blind_compensation_takes_the_recordings_condition(world, gate):
    """A blind compensation needs the gate; "fixed" returns the gate's condition of the recording,
    "neighbourhood" chooses among its neighbours only (none is no candidate), and a recording
    the gate calls dry is none for both."""
    cfg, model = world["cfg"], world["model"]
    opts = options_for("avhmm+")
    grids = Compensation.grids()
    with pytest.raises(InputError, match="gate"):
        choose_condition(model, world["wet"], grids["blind"], cfg, FPS, opts)
    fixed, _, info = choose_condition(model, world["wet"], grids["blind"], cfg, FPS, opts, gate)
    assert fixed == gate.condition(world["wet"], cfg, FPS)[0] and "rt60_s" in info["blind"]
    near, _, info = choose_condition(model, world["wet"][:120], grids["blind+nn"], cfg, FPS, opts, gate,
                                     recording=world["wet"])
    assert near in neighbourhood(fixed) and not near.clean and len(info["candidates"]) == 3
    dry = world["train"][1]
    assert gate.condition(dry, cfg, FPS)[0].clean
    for kind in ("blind", "blind+nn"):
        assert choose_condition(model, dry, grids[kind], cfg, FPS, opts, gate)[0].clean
