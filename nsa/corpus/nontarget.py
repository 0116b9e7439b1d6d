"""Coughs and sighs of the voice world's speakers: non-target sounds built from their physiology.

A new user who tries the head with something that is none of its four actions most often
coughs or sighs, and the default classifier animates those as sneezes, laughs or yawns. The
generated coughs of ``nsa.corpus.other_sounds`` are noise bursts through a fixed resonance, not
the voice world's speakers, and do not resemble real coughs (docs/results/classifier_open_set.md,
"Cough against sneeze"). Here a cough and a sigh are scripts for the same synthesiser, speakers,
vowel drift and recording channel as the world's actions (``nsa.corpus.voice_world``), so what
tells them from an action is how the sound is built, not who or what synthesised it. Ranges:

* **Cough** (Korpáš, Sadloňová & Vrabec 1996; Morice et al. 2007, ERS guidelines): an
  inspiratory phase (an inspiration, flow noise ``INSPIRATION_DB`` below the cough, as the
  world's), a compressive phase with the glottis closed (``COMPRESSION_S``, ~0.2 s: silence),
  then the expulsive phase: an explosive burst as the glottis opens (``BURST_S`` 30-50 ms,
  broadband, rising within ``BURST_RISE_S`` a few ms), an intermediate phase of turbulent flow
  through the open tract (a whispered vowel: aspiration through the formants, falling), and in
  some coughs a voiced third phase as the vocal folds close (``P_VOICED``). A cough sound is
  ``COUGH_S`` 0.3-0.5 s long; coughs come single or in bouts (``BOUT``) at ``BOUT_INTERVAL_S``
  0.3-0.5 s onset to onset, one inspiration before the bout.
* **Sigh** (Vlemincx et al. 2013; Li et al. 2016; Ramirez 2014): a deep inspiration of about
  twice the tidal volume, often biphasic (a normal inspiration with a second one on top,
  ``SIGH_SECOND_INSPIRATION``), a brief hold, then a longer expiration (``SIGH_PHASES_S``; a
  resting breath's inspiration-to-expiration ratio is about 1:2): passive recoil decaying with
  the respiratory time constant (``voice_world.RECOIL_TAU_S``), breathy flow through a relaxed,
  half-open mouth, with a voiced release ('haa', falling f0) in some (``P_SIGH_VOICED``). The
  deep, fast inspiration is louder than a tidal one (``SIGH_INSPIRATION_DB``), our assumption.
* **What tells a sigh from a yawn** (Provine 1986; Barbizet 1958): a yawn is a long inspiration
  (~4-6 s of a ~6 s act) with the mouth wide open, an acme, and a *shorter* expiration; a sigh's
  inspiration is shorter than its expiration, through a mouth only slightly open
  (``SIGH_JAW``), with no acme. The world's yawns (``voice_world.yawn``) keep their ranges; the
  sigh's are drawn apart from them on these two points only.

Rendered as ``voice_world`` renders an action (``nontarget_take``): a speaker of
``sample_speaker(index, seed, version)``, the take's vowel quality (``_vary_vowel``), the world's
channel (``WORLD_CHANNEL_RANGES``; from version 7 its SNR from sound levels, from 8 the source at
the take's effort), each take seeded by (seed, speaker, kind, take) on streams of its own, so the
world's action takes do not change. ``NONTARGET_VERSION`` names what is generated (caches key on it).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.fft import next_fast_len

from nsa.corpus.actions import Script, _new, env
from nsa.corpus.channel import apply_channel, draw_channel
from nsa.corpus.voice import synthesize
from nsa.corpus.voice_world import (
    ARTIC_KEY,
    FRICATION_HIGH_HZ,
    FRICATION_LOW_HZ,
    RECOIL_TAU_S,
    SPEAKER_RANGES,
    WORLD_CHANNEL_RANGES,
    WORLD_SR,
    Speaker,
    _at_rate,
    _effort_source,
    _f0_cap,
    _inspiration,
    _levels,
    _vary_vowel,
    sample_speaker,
)
from nsa.io.audio import resample

NONTARGET_VERSION = 1  # bump whenever a generated cough or sigh would change
NONTARGETS: tuple[str, ...] = ("cough", "sigh")
_KEYS = {"cough": 0xC0F, "sigh": 0x5164}  # each kind's random streams, apart from the actions' (0-3) and speech's
# Cough (module docstring): phases in seconds
PRE_INSPIRATION_S = (0.3, 0.9)
COMPRESSION_S = (0.15, 0.25)
BOUT_COMPRESSION_S = (0.04, 0.12)  # within a bout the glottis closes again briefly, no new inspiration
BURST_S = (0.03, 0.05)
BURST_RISE_S = (0.002, 0.008)
COUGH_S = (0.3, 0.5)
BOUT = (1, 5)                      # coughs per bout, inclusive; single coughs as often as bouts
P_SINGLE = 0.5
BOUT_INTERVAL_S = (0.3, 0.5)
P_VOICED = 0.5                     # a voiced third phase
VOICED_S = (0.05, 0.15)
INTERMEDIATE_DROP_DB = (3.0, 8.0)   # the turbulent phase's start below the burst's peak flow ...
INTERMEDIATE_FALL_DB = (6.0, 20.0)  # ... and its further fall to its end
COUGH_JAW = (0.4, 0.9)             # the mouth open in the expulsive phase
# Sigh (module docstring)
SIGH_PHASES_S = {"inhale": (0.8, 2.0), "hold": (0.0, 0.4), "exhale": (1.5, 4.0)}
SIGH_SECOND_INSPIRATION = 0.6      # share of sighs whose inspiration is biphasic
SIGH_INSPIRATION_DB = (-25.0, -5.0)
SIGH_JAW = (0.1, 0.4)
P_SIGH_VOICED = 0.5
SIGH_F0 = (0.8, 1.3)               # the voiced release's f0 at its start, relative to the speaker's modal f0
SIGH_F0_FALL = (0.15, 0.4)


def cough(spk: Speaker, rng: np.random.Generator, lead: float, trail: float) -> Script:
    """A single cough or a bout (module docstring)."""
    n = 1 if rng.random() < P_SINGLE else int(rng.integers(2, BOUT[1] + 1))
    inspiration = float(rng.uniform(*PRE_INSPIRATION_S))
    onsets = [lead + inspiration + float(rng.uniform(*COMPRESSION_S))]
    for _ in range(n - 1):
        onsets.append(onsets[-1] + float(rng.uniform(*BOUT_INTERVAL_S)))
    lengths = [float(rng.uniform(*COUGH_S)) for _ in onsets]
    for i in range(n - 1):  # the next compression needs its moment: a cough in a bout is cut short
        lengths[i] = min(lengths[i], onsets[i + 1] - onsets[i] - float(rng.uniform(*BOUT_COMPRESSION_S)))
    s = _new(onsets[-1] + lengths[-1] + 0.1 + trail)
    t = s.t
    s.add("inhale", _inspiration(rng) * env(t, lead, lead + inspiration, 0.1, 0.05))
    s.events.append(("inhale", float(lead), float(lead + inspiration)))
    for k, (on, length) in enumerate(zip(onsets, lengths)):
        amp = float(rng.uniform(0.7, 1.0)) * (float(rng.uniform(0.6, 1.0)) if k else 1.0)
        burst = float(rng.uniform(*BURST_S))
        rise = float(rng.uniform(*BURST_RISE_S))
        # the explosive phase: flow through the opening glottis, broadband (aspiration through the
        # tract and frication beyond it), then the intermediate phase's turbulence, falling
        # (the burst is the peak flow: the turbulent phase starts below it and falls on)
        start = 10 ** (-float(rng.uniform(*INTERMEDIATE_DROP_DB)) / 20)
        fall = 10 ** (-float(rng.uniform(*INTERMEDIATE_FALL_DB)) / 20)
        decay = np.clip((t - on - burst) / max(length - burst, 1e-3), 0.0, 1.0)
        flow = env(t, on, on + length - 0.03, rise, 0.03) * np.where(t < on + burst, 1.0, start * fall ** decay)
        s.add("aspiration", amp * flow)
        s.add("frication", amp * float(rng.uniform(0.2, 0.6)) * env(t, on, on + burst, rise, 0.02))
        jaw = float(rng.uniform(*COUGH_JAW))
        s.hold_max("jaw_open", jaw * env(t, on - 0.03, on + length - 0.05, 0.02, 0.05))
        s.events += [("compression", float(on - 0.1), float(on)), ("burst", float(on), float(on + burst)),
                     ("intermediate", float(on + burst), float(on + length))]
        if rng.random() < P_VOICED:  # the vocal folds close into the expiration's end
            v_len = min(float(rng.uniform(*VOICED_S)), 0.6 * (length - burst))
            v_on = on + length - v_len
            v = amp * float(rng.uniform(0.3, 0.8)) * env(t, v_on, on + length - 0.02, 0.015, 0.03)
            s.hold_max("voicing", v)
            f0 = min(float(rng.uniform(0.9, 1.6)), _f0_cap(spk))
            s.tracks["f0_rel"] = np.where(v > 1e-3, f0 * (1 - 0.1 * np.clip((t - v_on) / v_len, 0, 1)),
                                          s.tracks["f0_rel"])
            s.events.append(("voiced", float(v_on), float(on + length)))
    return s


def sigh(spk: Speaker, rng: np.random.Generator, lead: float, trail: float) -> Script:
    """A sigh: a deep, often biphasic inspiration, a brief hold, a longer expiration (module docstring)."""
    r = SIGH_PHASES_S
    inhale, hold = float(rng.uniform(*r["inhale"])), float(rng.uniform(*r["hold"]))
    exhale = max(float(rng.uniform(*r["exhale"])), 1.1 * inhale)  # a sigh's expiration outlasts its inspiration
    ex_on = lead + inhale + hold
    s = _new(ex_on + exhale + trail)
    t = s.t
    jaw = float(rng.uniform(*SIGH_JAW))
    level = 0.6 * 10 ** (float(rng.uniform(*SIGH_INSPIRATION_DB)) / 20)
    if rng.random() < SIGH_SECOND_INSPIRATION:  # a tidal inspiration, then a second one on top
        split = lead + inhale * float(rng.uniform(0.5, 0.7))
        s.add("inhale", 0.6 * level * env(t, lead, split - 0.05, 0.15, 0.08))
        s.add("inhale", level * env(t, split, lead + inhale, 0.05, 0.1))
    else:
        s.add("inhale", level * env(t, lead, lead + inhale, 0.2, 0.1))
    s.hold_max("jaw_open", jaw * env(t, lead, ex_on + 0.8 * exhale, 0.3, 0.2 * exhale))
    tau = float(rng.uniform(*RECOIL_TAU_S)) * exhale / 1.5  # braked by the relaxed glottis: a long sigh falls slower
    ex = env(t, ex_on, ex_on + exhale, float(rng.uniform(0.05, 0.2)), float(rng.uniform(0.3, 0.8))) \
        * np.exp(-np.clip(t - ex_on, 0, None) / tau)
    s.add("aspiration", float(rng.uniform(0.5, 1.0)) * ex)
    if rng.random() < P_SIGH_VOICED:  # the 'haa': voicing while the pressure lasts, f0 falling
        v = float(rng.uniform(0.2, 0.6)) * ex * (ex > float(rng.uniform(0.1, 0.4)))
        s.hold_max("voicing", v)
        frac = np.clip((t - ex_on) / exhale, 0, 1)
        f0 = min(float(rng.uniform(*SIGH_F0)), _f0_cap(spk)) * (1 - float(rng.uniform(*SIGH_F0_FALL)) * frac)
        s.tracks["f0_rel"] = np.where(v > 1e-3, f0, s.tracks["f0_rel"])
    s.events += [("inhale", float(lead), float(lead + inhale)), ("exhale", float(ex_on), float(ex_on + exhale))]
    return s


_SCRIPTS = {"cough": cough, "sigh": sigh}


def nontarget_take(index: int, kind: str, take: int = 1, seed: int = 0, sr: int = WORLD_SR,
                   channel: bool = True, version: int = 4) -> tuple[np.ndarray, dict]:
    """(audio (n,) float32 at ``sr``, info) of world speaker ``index``'s ``take`` of ``kind``
    (``NONTARGETS``), between ``lead_s`` and ``trail_s`` of room noise as a world take is, through
    the world's recording channel unless ``channel=False``; ``version``: the world version whose
    speakers (from 6 a normal voice source), channel SNR (from 7) and effort (from 8) it takes."""
    if kind not in _SCRIPTS:
        raise ValueError(f"unknown non-target {kind!r}; expected one of {NONTARGETS}")
    key = _KEYS[kind]
    spk = sample_speaker(index, seed, version)
    rng = np.random.default_rng([seed, index, key, take, 0x3071D])
    lead, trail = (float(rng.uniform(*SPEAKER_RANGES[k])) for k in ("lead_s", "trail_s"))
    script = _SCRIPTS[kind](spk, rng, lead, trail)
    _vary_vowel(script, rng)
    voice_dba, snr_db, _ = _levels(np.random.default_rng([seed, index, key, take, ARTIC_KEY, 2]))
    if version >= 8:
        spk = _effort_source(spk, voice_dba)
    band = (float(rng.uniform(*FRICATION_LOW_HZ)), float(rng.uniform(*FRICATION_HIGH_HZ)))
    n = next_fast_len(int(round(script.duration * WORLD_SR)), real=True)
    audio = synthesize(spk, script, WORLD_SR, n, rng, open_q=spk.open_q, close_q=spk.close_q,  # type: ignore[arg-type]
                       frication_hz=band)
    ch = None
    if channel:
        ch_rng = np.random.default_rng([seed, index, key, take, 0xC4A])
        ch = _at_rate(draw_channel(ch_rng, WORLD_CHANNEL_RANGES), WORLD_SR)
        if version >= 7 and ch.snr_db is not None:
            ch = replace(ch, snr_db=snr_db)
        audio = apply_channel(audio, WORLD_SR, ch, ch_rng)
    info = {"speaker": spk.sid, "kind": kind, "take": take, "version": version, "lead_s": lead, "trail_s": trail,
            "duration_s": script.duration, "events": script.events,
            "channel": None if ch is None else ch.to_dict()}
    return resample(audio, WORLD_SR, sr), info
