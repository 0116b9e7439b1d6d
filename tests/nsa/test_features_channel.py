"""Channel invariance (issue 9): a corpus take as the user brings it (``nsa.corpus.channel.
recordings``: WAV 48/16/8 kHz, OGG Vorbis, MP3 128k, +20 dB pink noise, a 0.5 s room, none of
them the corpus channel model's generators) reads like the pristine take, at the front end and
through the default bank as replay uses it with no profile. bench/bench_channel.py measures the
same on 8 takes (docs/results/channel_invariance.md)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import fftconvolve

from nsa.corpus.channel import _user_rng, user_noise, user_room_ir
from nsa.corpus.make import TakeSpec, generate_take
from nsa.features import mfcc

SR = 48000
_DB = 10 / np.log(10)


def _cepstral_error(ref: np.ndarray, A: np.ndarray) -> float:
    """Mean over c1..c12 of the RMS change on the pristine take's active frames, in sd units."""
    act = ref[:, 0] * _DB > 10
    return float((np.sqrt(np.mean((A[act, 1:] - ref[act, 1:]) ** 2, 0)) / ref[act, 1:].std(0)).mean())


@pytest.fixture(scope="module")
def room() -> np.ndarray:
    return user_room_ir(SR)


@pytest.mark.parametrize("action", ["laugh", "sneeze"])
def test_level_floor_brings_noisy_and_reverberant_cepstra_back(action: str, room: np.ndarray) -> None:
    """With ``level_floor_db = 20`` (shipped), the +20 dB noise copy's cepstra move much less
    (measured: 0.33-0.75 sd against 1.1-1.2 with plain log bands, four actions) and the room
    copy's less (0.78-0.83 against 0.95-1.0); seeded by the take and ``recordings``' seed 0."""
    print("[seed] take P02 9 (corpus seed 0), user noise seed 0")
    x = generate_take(TakeSpec(1, action, 9, 0, 60, SR, 0.3, 1.5, "none"))[0].astype(np.float64)
    copies = {"noise": user_noise(x, 20.0, SR, _user_rng(0)),
              "room": fftconvolve(x, room)[: len(x)]}
    err = {}
    for R in (0.0, 20.0):
        ref = mfcc(x, SR, level_floor_db=R)
        for name, y in copies.items():
            err[name, R] = _cepstral_error(ref, mfcc(y, SR, level_floor_db=R))
    print({f"{k[0]} floor {k[1]:g} dB": round(v, 3) for k, v in err.items()})
    assert err["noise", 20.0] < 0.75 * err["noise", 0.0]
    assert err["room", 20.0] < 0.95 * err["room", 0.0]


@pytest.fixture(scope="module")
def replay_bank():
    """The classifier and bank replay uses with no profile and no ``--model``: the default bank's
    classifier, the default bank's audio widened to the voice world."""
    from nsa.hmm.bank_classifier import default_classifier
    from nsa.hmm.train import default_bank
    from nsa.hmm.world_bank import world_adapted

    return default_classifier(default_bank()), world_adapted(default_bank())


def _copies_through_replay(replay_bank, folder, take: int, actions: tuple[str, ...], seed: int,
                           names: tuple[str, ...], hows: dict) -> list[dict]:
    """Per take of P01 and copy: the action chosen and, per blend in ``hows``, the face
    (head frame) and its RMS against the capture, as replay synthesises an event."""
    from nsa.corpus import make_corpus
    from nsa.corpus.channel import recordings
    from nsa.dataset import Dataset
    from nsa.hmm.takes import prepare_takes
    from nsa.io.audio import load_audio
    from nsa.live.choose import choose_model
    from nsa.live.replay import synthesize_event
    from nsa.research.evaluate import rms_mm

    clf, bank = replay_bank
    ds = Dataset.load(make_corpus(folder / "c", performers=1, takes=take, seed=0, channel="none",
                                  actions=actions))
    out = []
    for rec in [r for r in ds.takes if r.take == take]:
        tk = ds.load_take(rec)
        prepared, = prepare_takes([tk], bank.preprocessor, bank.features)
        files = recordings(tk.audio, tk.sr, folder / rec.take_id, seed=seed)
        for name in names:
            A = bank.audio_features(load_audio(files[name], bank.sr).samples)[: len(prepared.X)]
            choice = choose_model(bank, A, clf)
            row = {"take": rec.take_id, "copy": name, "action": choice.action, "true": rec.action}
            for label, how in hows.items():
                frames, _, used = synthesize_event(bank, A, choice, how)
                row[label] = {"X": frames.markers, "rms": rms_mm(frames.markers, prepared.X[: len(A)]),
                              "models": used["models"]}
            out.append(row)
    return out


@pytest.mark.slow
def test_channel_copies_through_the_default_bank(tmp_path, replay_bank) -> None:
    """Each copy of an unseen take (P01 take 9, laugh) through the bank replay uses with no
    profile and no ``--model`` (``replay_bank``; the event synthesised as replay does, the blend
    of the action's near-tied models): the same action as the pristine take for every copy, and
    the face RMS against the capture within 10 % of the pristine RMS for every WAV, OGG and MP3
    copy. The noise and room copies' RMS is printed; the 10 % target is not met for them on
    every take (bench/bench_channel.py), so it is held only to not doubling. A few s with the
    bank, classifier and world-adapted bank cached (minutes when one is built first), hence slow."""
    from nsa.corpus.channel import RECORDINGS
    from nsa.live.replay import DEFAULT_BLEND

    rows = _copies_through_replay(replay_bank, tmp_path, 9, ("laugh",), 9, RECORDINGS,
                                  {"blend": DEFAULT_BLEND})
    ref = rows[0]
    assert ref["copy"] == "wav_48k"
    for r in rows:
        ratio = r["blend"]["rms"] / ref["blend"]["rms"]
        print(f"{r['take']} {r['copy']}: {r['action']} ({r['blend']['models']}) RMS "
              f"{r['blend']['rms']:.3f} mm, ratio {ratio:.3f}")
        assert r["action"] == ref["action"] == r["true"], r["copy"]
        if r["copy"] in ("noise_20db", "reverb_0.5s"):
            assert ratio < 2, r["copy"]
        else:
            assert abs(ratio - 1) <= 0.10, r["copy"]


@pytest.mark.slow
def test_the_blend_keeps_noisy_and_reverberant_copies_nearer_the_pristine_rms(tmp_path, replay_bank) -> None:
    """Take 10 of P01 (every action; neither the bench's takes nor the dev set the blend was
    chosen on; noise seed 10), the +20 dB noise and the room copy through replay's event
    synthesis: with the blend of near-tied models (``DEFAULT_BLEND``) the face RMS against the
    capture stays nearer the pristine copy's (mean |log ratio| over the 8 copies) than with the
    single best model (``SINGLE_MODEL``, the path before the blend), and the face itself moves
    less from the pristine copy's face. Measured when written (world-adapted default bank):
    |log ratio| 0.29 -> 0.25, face change 1.26 -> 1.00 mm. About 10 s with the banks cached
    (minutes when one is built first), hence slow."""
    from nsa.live.replay import DEFAULT_BLEND, SINGLE_MODEL
    from nsa.research.evaluate import rms_mm

    print("[seed] corpus seed 0, take 10 of P01, recordings seed 10")
    hows = {"single": SINGLE_MODEL, "blend": DEFAULT_BLEND}
    rows = _copies_through_replay(replay_bank, tmp_path, 10, ("laugh", "cry", "sneeze", "yawn"), 10,
                                  ("wav_48k", "noise_20db", "reverb_0.5s"), hows)
    pristine = {r["take"]: r for r in rows if r["copy"] == "wav_48k"}
    log_ratio: dict[str, list[float]] = {k: [] for k in hows}
    change: dict[str, list[float]] = {k: [] for k in hows}
    for r in rows:
        if r["copy"] == "wav_48k":
            continue
        p = pristine[r["take"]]
        assert r["action"] == p["action"], (r["take"], r["copy"])
        for k in hows:
            log_ratio[k].append(abs(float(np.log(r[k]["rms"] / p[k]["rms"]))))
            change[k].append(rms_mm(r[k]["X"], p[k]["X"]))
        print(r["take"], r["copy"], {k: round(r[k]["rms"] / p[k]["rms"], 3) for k in hows},
              "face change mm", {k: round(change[k][-1], 3) for k in hows})
    mean = {k: (float(np.mean(log_ratio[k])), float(np.mean(change[k]))) for k in hows}
    print("mean |log RMS ratio|, mean face change (mm):", mean)
    assert mean["blend"][0] < mean["single"][0]
    assert mean["blend"][1] < mean["single"][1]
