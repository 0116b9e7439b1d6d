"""The voice world (nsa.corpus.voice_world): seeded, drawn from its documented ranges, through the
recording channel; and the corpus it must not touch stays unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from nsa.corpus.make import TakeSpec, generate_take
from nsa.corpus.voice_world import (SOB_RATE_HZ, SPEAKER_RANGES, WORLD_CHANNEL_RANGES, WORLD_SCRIPTS, WORLD_SR,
                                    YAWN_PHASES_S, sample_speaker, world_take)
from nsa.markers import ACTIONS

# Per take: the RMS of the audio in 8 equal parts, then of the markers (about their mean, gaps left
# out) in 8 equal parts. Until session 26 these were sha256 digests of the bytes, computed with the
# corpus code before the world's optional parameters were added to nsa.corpus.voice (commit bbe991b);
# the same code then gave another digest for the yawn's audio on a rebuilt machine (another CPU: the
# last bits of float arithmetic, not the code; the paper protocol moved by under 0.4 %), so bytes are
# not what a machine guarantees. These values were computed on that machine with code whose digests
# had matched bbe991b's. rtol 1e-6 keeps the guard: raising noise_mm from 0.3 to 0.31 moves them by
# 1e-4 to 4e-4.
CORPUS_TAKES = {
    (0, "laugh", "world"): (0.000302601594, 0.165292344, 0.0569295052, 0.0395098162, 0.022708807, 0.0111118956,
                            0.00341595513, 0.000296646366, 9.2070004, 6.40090967, 3.21085947, 6.51400598, 8.55628714,
                            7.15090374, 2.66313764, 7.13468861),
    (0, "cry", "none"): (0.0948250814, 0.096249459, 0.0679863265, 0.0150665751, 0.0450354623, 0.034454474, 0.0556749478,
                         0.00195325946, 5.58530163, 2.78627945, 2.13722377, 2.22456951, 1.84782204, 1.69744382,
                         2.40183129, 5.09867644),
    (5, "sneeze", "world"): (0.000299532999, 0.0330249302, 0.0491091812, 0.0556556601, 0.0664460401, 0.0644816817,
                             0.0040419918, 0.000300022849, 1.58739652, 1.70722393, 3.33197721, 6.15468212, 8.70663468,
                             18.4283512, 2.1282419, 1.92564883),
    (5, "yawn", "world"): (0.000775243764, 0.00311055596, 0.00706757194, 0.0120541094, 0.012077747, 0.0391455323,
                           0.03147151, 0.00936421239, 9.00285067, 5.10080519, 2.57096899, 4.82575493, 6.30822623,
                           6.45228259, 3.62532807, 5.73859048),
}


def _take_fingerprint(audio: np.ndarray, x: np.ndarray, parts: int = 8) -> np.ndarray:
    x = np.asarray(x, np.float64)
    audio_rms = [np.sqrt(np.mean(s ** 2)) for s in np.array_split(np.asarray(audio, np.float64), parts)]
    marker_rms = [np.sqrt(np.nanmean(s ** 2)) for s in np.array_split(x - np.nanmean(x, axis=0), parts)]
    return np.array(audio_rms + marker_rms)


@pytest.mark.parametrize("perf,action,channel", list(CORPUS_TAKES))
def test_corpus_takes_are_unchanged(perf: int, action: str, channel: str) -> None:
    audio, x, _ = generate_take(TakeSpec(perf, action, 3, 0, 60, 48000, 0.3, 1.5, channel))
    np.testing.assert_allclose(_take_fingerprint(audio, x), CORPUS_TAKES[(perf, action, channel)], rtol=1e-6)


def test_the_fingerprint_sees_a_small_change_of_the_corpus() -> None:
    """The guard is not loose: 0.01 mm more marker noise (0.3 -> 0.31) fails it."""
    audio, x, _ = generate_take(TakeSpec(5, "yawn", 3, 0, 60, 48000, 0.31, 1.5, "world"))
    with pytest.raises(AssertionError):
        np.testing.assert_allclose(_take_fingerprint(audio, x), CORPUS_TAKES[(5, "yawn", "world")], rtol=1e-6)


def test_speakers_are_seeded_and_span_overlapping_ranges() -> None:
    print("[seed] world speakers: 0")
    spk = [sample_speaker(i) for i in range(300)]
    assert sample_speaker(7) == spk[7] and sample_speaker(7, seed=1) != spk[7]
    groups = {g: [s for s in spk if s.group == g] for g in ("child", "female", "male")}
    assert all(len(v) >= 20 for v in groups.values())
    for g, members in groups.items():
        f0 = np.array([s.f0 for s in members])
        lo, hi = SPEAKER_RANGES[f"{g}_f0"]
        assert f0.min() >= lo and f0.max() <= hi
        assert f0.max() - f0.min() > 0.7 * (hi - lo)  # the range is used, not a point
    # women and men overlap in f0 and vocal-tract length: no single trait tells the sexes apart
    assert max(s.f0 for s in groups["male"]) > min(s.f0 for s in groups["female"])
    assert max(s.vtl_cm for s in groups["female"]) > min(s.vtl_cm for s in groups["male"])
    jit = np.array([s.jitter for s in spk])
    assert np.median(jit) < 0.02 < jit.max()  # mostly smooth voices, some rough ones


def _scripts(action: str, n: int = 60):
    out = []
    for i in range(n):
        rng = np.random.default_rng([0, i, ACTIONS.index(action)])
        out.append(WORLD_SCRIPTS[action](sample_speaker(i), rng, 0.5, 0.5))
    return out


def test_laughs_are_bouts_of_1_to_12_calls_of_every_kind() -> None:
    kinds, rates, calls = set(), [], []
    for s in _scripts("laugh"):
        ev = [e for e in s.events if e[0].startswith("call:")]
        kinds |= {e[0] for e in ev}
        calls.append(len(ev))
        rates += [1.0 / (e[2] - e[1]) for e in ev]
    assert kinds == {"call:voiced", "call:unvoiced", "call:snort"}
    assert min(calls) >= 1 and max(calls) > 12  # several bouts of up to 12 calls each
    assert 3.5 * 0.85 / 1.3 <= min(rates) and max(rates) <= 6.0 * 1.15 / 0.75


def test_sneezes_short_with_and_without_the_inhale_and_yawns_long() -> None:
    sneezes = _scripts("sneeze")
    lengths = [s.duration - 1.0 for s in sneezes]
    with_ah = [any(e[0] == "ah" for e in s.events) for s in sneezes]
    assert min(lengths) >= 0.1 and np.median(lengths) < 1.5
    assert 0 < sum(with_ah) < len(sneezes)
    yawns = [s.duration - 1.0 for s in _scripts("yawn")]
    lo, hi = (sum(YAWN_PHASES_S[k][i] for k in ("inhale", "acme", "exhale")) for i in (0, 1))
    assert min(yawns) >= lo and max(yawns) <= hi and np.median(yawns) > np.median(lengths)
    assert max(yawns) > 6.0  # Provine's yawns of 6 s and more are in the world
    cries = _scripts("cry")
    assert all({"gasp", "sniff"} & {e[0] for e in s.events} or len(s.events) > 1 for s in cries)
    assert {"sob", "wail", "whimper", "gasp", "sniff"} <= {e[0] for s in cries for e in s.events}


def test_cries_hold_trains_of_sobs_at_the_slow_end_of_a_laughs_rate() -> None:
    rates = []
    for s in _scripts("cry", 80):
        on = [e[1] for e in s.events if e[0] == "sob"]
        steps = np.diff(on)
        rates += [1.0 / d for d in steps if d < 1.0 / SOB_RATE_HZ[0] + 1e-6]  # within a train
    assert len(rates) > 50
    assert SOB_RATE_HZ[0] - 1e-6 <= min(rates) and max(rates) <= SOB_RATE_HZ[1] + 1e-6
    assert np.percentile(rates, 90) > 3.0  # overlapping a slow laugh (3.5 /s)


def _energy_db(audio: np.ndarray, sr: int) -> np.ndarray:
    from nsa.classify import default_features
    from nsa.hmm.takes import audio_features

    return audio_features(audio, sr, FPS, default_features())[:, 0] * 10 / np.log(10)


FPS = 60.0


def test_a_yawns_inspiration_is_quiet_and_its_expiration_decays() -> None:
    """The synthesised audio itself (no channel): the inspiration's flow noise lies well below
    the expiration's start (INSPIRATION_DB, passive recoil), and the expiration is loudest at its
    start (RECOIL_TAU_S)."""
    gaps, decays = [], []
    for i in range(16):
        audio, info = world_take(i, "yawn", channel=False)
        e = _energy_db(audio, WORLD_SR)
        ph = {k: (int(a * FPS), int(b * FPS)) for k, a, b in info["events"]}
        (i0, i1), (x0, x1) = ph["inhale"], ph["exhale"]
        third = max(1, (x1 - x0) // 3)
        start = np.percentile(e[x0:x0 + third], 90)
        gaps.append(start - np.median(e[i0 + (i1 - i0) // 4:i1]))
        decays.append(start - np.percentile(e[x1 - third:x1], 90))
    print("yawn inspiration below the expiration (dB):", np.round(gaps, 1).tolist())
    assert np.median(gaps) >= 10.0 and np.mean(np.array(gaps) > 3.0) >= 0.75  # voiced ingressive ones excepted
    assert np.median(decays) >= 6.0 and min(decays) > 0.0


def test_a_world_yawn_or_cry_is_one_event_for_the_live_detector() -> None:
    """A yawn (a long inspiration, an acme, an expiration: seconds) and a cry (sobs, wails and
    gasps) are one vocal episode: the live detector (config/live.toml [detect]) makes one event
    of each, holding its loudest moment, rather than fragments whose first could be mistaken."""
    from nsa.classify import default_features
    from nsa.live.config import LiveConfig
    from nsa.live.events import EventDetector, band_level, detect_events

    detect = dict(LiveConfig.load().detect)
    for action in ("yawn", "cry"):
        one = []
        for i in range(12):
            audio, _ = world_take(i, action)
            e = _energy_db(audio, WORLD_SR)
            det = EventDetector(fps=FPS, **detect)   # (the band level confirms, when [detect] level_s asks)
            level = band_level(audio, WORLD_SR, FPS, len(e), default_features()) if det.reads_level else None
            ev = detect_events(e * np.log(10) / 10, det, level=level)
            one.append(len(ev) == 1 and ev[0].onset <= int(np.argmax(e)) < ev[0].offset)
        assert np.mean(one) >= 0.9, (action, one)


def test_a_world_take_is_seeded_quiet_around_the_sound_and_channelled() -> None:
    a, info = world_take(3, "laugh", sr=48000)
    b, _ = world_take(3, "laugh", sr=48000)
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.float32 and np.isfinite(a).all() and np.abs(a).max() <= 1.0
    assert len(a) == round(len(world_take(3, "laugh", sr=WORLD_SR)[0]) * 48000 / WORLD_SR)
    lead = int(info["lead_s"] * 48000)
    assert np.std(a[: lead // 2]) < 0.5 * np.std(a[lead:])
    channels = [world_take(i, "sneeze")[1]["channel"] for i in range(12)]
    assert any(c for c in channels)  # most takes meet a channel ...
    for c in channels:  # ... recorded at the world's 16 kHz: nothing above its Nyquist
        assert c.get("sample_rate", 0) < WORLD_SR and c.get("codec_lowpass_hz", 0) < 0.45 * WORLD_SR
    snr = [c["snr_db"] for c in (world_take(i, "cry")[1]["channel"] for i in range(40)) if "snr_db" in c]
    lo, hi = WORLD_CHANNEL_RANGES["snr_db"]
    assert lo <= min(snr) and max(snr) <= hi and max(snr) > 40.0  # close-talking phones, past the corpus's 35
    clean, _ = world_take(3, "laugh", channel=False)
    assert not np.array_equal(clean, world_take(3, "laugh")[0]) or info["channel"] == {}
