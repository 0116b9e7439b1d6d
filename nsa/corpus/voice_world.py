"""The voice world: audio-only takes of the four actions from many synthetic speakers, for the
shipped default action classifier (``nsa.hmm.bank_classifier``).

The corpus (``nsa.corpus.make``) has 8 performers because every take also needs a face, and its
actions are timed one way (a laugh is 3-8 bursts at 4-5 /s, a sneeze always has its 'ah-ah'
build). A classifier needs only audio, so it can learn from a much wider world: here every
speaker and every take is drawn from broad ranges taken from the literature on these sounds (not
fitted to any recording), and every take passes through the corpus's recording channel
(``nsa.corpus.channel``). Ranges: ``SPEAKER_RANGES`` and the action functions below, listed in
docs/CORPUS.md ("The voice world").

* Speakers: children, women and men in overlapping ranges of modal f0 (75-400 Hz), vocal-tract
  length (10.5-19 cm), jitter (up to rough/creaky voices), shimmer, breathiness, glottal open and
  closing quotients (pressed to breathy), loudness.
* Laughter (Bachorowski, Smoski & Owren 2001; Provine 1996): episodes of 1-3 bouts, each of 1-12
  calls at 3.5-6 calls/s, voiced (song-like, f0 well above modal), unvoiced (breathy 'h-h-h') or
  snort-like; inhalations between bouts.
* Crying: sobs (0.15-0.6 s), trains of sobs at 1.5-4 /s (each a gasp and a short exhalation),
  wails (0.6-2 s) and whimpers, f0 above modal with a 4-9 Hz tremor and falling within a unit,
  a breathy voice, separated by stuttered gasping or sniffing inhalations.
* Sneezes (0.3-1.5 s): with or without the 'ah-ah' inhale (quiet against the burst) and the
  glottis closed before it, an explosive frication burst with or without a voiced 'choo',
  stifled ones, sometimes two in a row.
* Yawns (1.5-8.5 s): a long inspiration, mostly flow noise 10-30 dB below the expiration
  (sometimes a voiced ingressive squeak), an acme (sometimes a held 'aaah'), and a voiced
  expiration falling in f0 (or rising to an early hump first), or a breathy sigh, sometimes
  ending in creak; some stifled, mouth nearly closed.
* Inspirations in every action are flow noise 10-30 dB below the take's phonation
  (``INSPIRATION_DB``), a sob's gasps 3-15 dB (``GASP_DB``). The recording channel is the
  corpus's, with SNRs up to 55 dB (close-talking phones) where the corpus stops at 35.

Synthesised at 16 kHz (the front end reads 100-3800 Hz; phones record at 8-16 kHz) and returned
at the caller's rate. Every take is seeded by (seed, speaker, action, take), so the world is the
same on every machine; ``WORLD_VERSION`` names it (caches key on it).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np
from scipy.fft import next_fast_len

from nsa.corpus.actions import CTRL_RATE, Script, _new, _smooth_noise, env
from nsa.corpus.capture import NO_CAPTURE, Capture
from nsa.corpus.channel import CHANNEL_RANGES, Channel, apply_channel, draw_channel
from nsa.corpus.voice import synthesize
from nsa.corpus.versions import SPEECH_VERSION, WORLD_VERSION, WORLD_VERSIONS
from nsa.io.audio import resample
from nsa.markers import ACTIONS

WORLD_SR = 16000
MAX_F0_HZ = 1000.0  # a laugh's f0 peaks stay below this even for children

SPEAKER_RANGES: dict[str, tuple[float, float]] = {
    "child_f0": (230.0, 400.0), "female_f0": (150.0, 290.0), "male_f0": (75.0, 170.0),
    "child_vtl_cm": (10.5, 13.5), "female_vtl_cm": (13.0, 16.0), "male_vtl_cm": (15.0, 19.0),
    "jitter": (0.003, 0.06), "shimmer": (0.02, 0.15), "breathiness": (0.0, 0.6),
    "loudness": (0.2, 1.0), "open_q": (0.35, 0.7), "close_q": (0.08, 0.3),
    "laugh_rate": (3.5, 6.0), "lead_s": (0.3, 1.5), "trail_s": (0.3, 1.5),
}
# Vowel quality per take, for every action alike: laughs are mostly schwa-like but range over
# the vowel space (Bachorowski et al. 2001), and cries and yawns are no more uniform. The jaw's
# opening is scaled, the lips spread, round and pull down by offsets that drift within a take.
VOWEL_RANGES: dict[str, tuple[float, float]] = {
    "jaw_scale": (0.5, 1.3), "lip_corner_pull": (0.0, 0.5), "lip_round": (0.0, 0.5),
    "lip_corner_depress": (0.0, 0.4), "lip_stretch": (0.0, 0.3), "drift_sd": (0.0, 0.12),
}
# Inspiration is flow noise: at the mouth a deep breath is roughly 20-40 dB SPL where a phonated
# vowel or sigh is 60-70 dB, so a yawn's or a sneeze's inspiration, or a laugh's inhalation
# (rarely voiced: Bachorowski et al. 2001), lies 10-30 dB below the take's phonation; a sob's
# gasp is a convulsive, audible inspiration, closer to it.
INSPIRATION_DB = (-30.0, -10.0)
GASP_DB = (-15.0, -3.0)
YAWN_INSPIRATION_DB = (-40.0, -10.0)  # a slow yawning inspiration can be all but silent
# Yawn phases (s): Barbizet 1958, Provine 1986 (a yawn about 6 s in all on average; the
# inspiration longest, the expiration faster).
YAWN_PHASES_S = {"inhale": (1.0, 4.0), "acme": (0.0, 1.5), "exhale": (0.5, 3.0)}
RECOIL_TAU_S = (0.3, 1.2)  # passive expiration's time constant, with some active braking
# Sobs: trains of short voiced or breathy exhalations, each after a gasp. The rate, 1.5-4 /s, is
# our assumption: it reaches the slow end of a laugh's, as heard out of context laughter and
# crying are confused (Lavan et al. 2015), so rhythm alone must not tell them apart.
SOB_RATE_HZ = (1.5, 4.0)
# Close-talking phone and headset recordings in a quiet room reach 40-55 dB SNR; the corpus's
# channel stops at 35 dB. The world's SNR spans both, so absolute level is no cue. The long-term
# spectrum varies more than the corpus's channel lets it: a phone's microphone and case are
# +-10 dB across the voice band, a close mouth adds a bass boost (proximity), and vocal effort
# tilts a voice's spectrum by several dB/octave; so the world's tilt and resonance are wider and
# the classifier cannot lean on the synthesiser's own spectral envelope.
WORLD_CHANNEL_RANGES = {**CHANNEL_RANGES, "snr_db": (5.0, 55.0), "tilt_db_oct": (-6.0, 6.0),
                        "eq_gain_db": (-12.0, 12.0)}
FRICATION_LOW_HZ = (400.0, 2500.0)   # the sneeze noise band's lower edge ...
FRICATION_HIGH_HZ = (4000.0, 9000.0)  # ... and upper edge (below Nyquist at 16 kHz)
P_CHILD = 0.15
# World 5: spectral motion the way voices move (``_spectral_motion``), drawn on its own random
# stream so a world-5 take is its world-4 take (same timing, same noise) plus these mechanisms.
# * Laughter (Bachorowski, Smoski & Owren 2001: call vowels vary from call to call, f0 jumps
#   between calls and within a bout by tens of %; Provine 1996: each call an aspirated 'h' into a
#   vowel): per call a vowel step (jaw and lips, sd per take) and an f0 step (log sd per take),
#   and an aspirated onset of 20-80 ms.
# * Sneezes: the release after the glottal closure is explosive, a broadband transient of tens
#   of ms rising within a few ms, while the tongue, lips and jaw move fast from the compression
#   posture to the open 'choo' (turbulent flow fluctuating at 15-40 Hz): a release of
#   ``SNEEZE_RELEASE_S`` and a fast articulatory sweep over the burst.
# * Crying: sustained wails hold a vowel with slow f0 contours (a rise-fall over the wail), their
#   tremor depth from none to the world-4 range, breath noise reduced in a steady wail.
# * Every action: a per-take articulatory wander of rate ``ARTIC_RATE_HZ`` (log-uniform: from a
#   held posture to syllable-rate movement, 4-8 Hz in speech) and depth ``ARTIC_SD``, so no action
#   has one rate of spectral change (domain randomisation; docs/CORPUS.md).
LAUGH_CALL_STEP_SD = {"jaw": (0.0, 0.3), "lips": (0.0, 0.3), "log_f0": (0.0, 0.2)}
LAUGH_GLIDE_SD = (0.0, 0.4)   # a call's own f0 rise or fall over the call (relative), sd per take
LAUGH_BREATHY = (0.0, 0.8)    # breath noise in a voiced call, relative to its voicing, per take
LAUGH_ONSET_S = (0.02, 0.08)
SNEEZE_RELEASE_S = (0.01, 0.06)
SNEEZE_SWEEP_HZ = (15.0, 40.0)
SNEEZE_SWEEP_SD = (0.1, 0.6)
SNEEZE_TURBULENCE = (0.2, 0.8)  # the burst's flow-noise level fluctuation (relative sd)
WAIL_GLIDE = (-0.15, 0.2)     # a wail's f0 rise-fall, relative to its level
WAIL_TREMOR = (0.0, 0.12)     # a steady wail's tremor depth (world 4: 0.03-0.12 in every cry)
ARTIC_RATE_HZ = (0.5, 12.0)
ARTIC_SD = (0.0, 0.2)
# Turbulent flow is not one stationary noise: in an explosive release or an aspirated 'h' the
# flow through the glottis, the velopharynx and the oral constrictions fluctuates within tens of
# ms, so the noise's spectral shape changes from frame to frame (the synthesiser's own noise
# sources are stationary filtered noise). Our assumption, as domain randomisation: in a livelier
# take's sneeze bursts and laugh onsets and unvoiced calls, 2-4 band noises (centres 300-6000 Hz,
# log-uniform) whose levels wander independently at 15-60 Hz by up to 10 dB (sd), at a level up to
# the segment's own (``_turbulence``).
TURBULENT_BANDS = (2, 4)
TURBULENT_CENTRE_HZ = (300.0, 6000.0)
TURBULENT_RATE_HZ = (15.0, 60.0)
TURBULENT_SD_DB = (2.0, 10.0)
TURBULENT_SEGMENTS = ("burst", "onset", "call:unvoiced", "call:snort")
STEADY_S = 0.25  # ``_steadier``'s running mean: slower than a laugh call or a 4-9 Hz tremor
MOTION_KEY = 0x5D7  # world 5's random stream
# World 6: world 5 with a voice source drawn from normal-voice norms. World 4's speakers draw
# jitter 0.3-6 % (log-uniform), shimmer 2-15 % and breathiness 0-0.6, far rougher than normal
# voices: MDVP's thresholds of normal are 1.04 % local jitter and 3.81 % shimmer (Kay Elemetrics;
# Baken & Orlikoff 2000), and the synthesised voiced frames came out with almost no harmonic comb
# (docs/results/spectral_dynamics.md: cepstral peak prominence near noise's). So most world-6
# speakers are modal voices within those norms, and a minority keeps world 4's rough, creaky or
# breathy upper range (domain randomisation spans, it does not centre on roughness). The source is
# redrawn on a stream of its own (``SOURCE_KEY``), so every other trait of a speaker is world 4's.
# The synthesiser's jitter is a random f0 factor on a grid at twice the modal f0, close to but not
# the same as per-cycle local jitter.
SOURCE_KEY = 0x50C
P_ROUGH = 0.15
MODAL_SOURCE = {"jitter": (0.002, 0.015), "shimmer": (0.01, 0.05), "breathiness": (0.0, 0.2)}
ROUGH_SOURCE = {"jitter": (0.015, 0.06), "shimmer": (0.05, 0.15), "breathiness": (0.2, 0.6)}
# World 6's phonation in laughs, cries and yawns: world 4's scripts add breath noise to their voicing
# (a cry's units 0.1-0.9 of the voicing, a yawn's voiced expiration 0.1-0.5, world 5's voiced laugh
# calls up to 0.8); a voice ranges from that breathy phonation to a clear, tonal one. Per take the
# breath noise where the take is voiced times a factor drawn log-uniformly here (1: world 4's), i.e.
# uniformly in dB over 34 dB of harmonics-to-noise ratio: our assumption, as domain randomisation.
# Sneezes are left as they are (a voiced 'choo' is voiced frication).
CLEAR_BREATH = (0.02, 1.0)
CLEAR_ACTIONS = ("laugh", "cry", "yawn")
CLEAR_VOICING = 0.05  # the voicing level from which the factor applies in full (a smooth mask)
# World 6's laughs: world 5's per-call f0 step widened (f0 varies strongly from call to call within
# a bout: Bachorowski, Smoski & Owren 2001); the vowel steps as world 5's.
LAUGH_CALL_STEP_SD_6 = {**LAUGH_CALL_STEP_SD, "log_f0": (0.0, 0.4)}
CLEAR_KEY = 0x6C1  # world 6's clearer-voicing stream
# World 7: world 6 heard through a channel whose SNR follows from sound levels, and articulators
# that move like articulators.
# * SNR. The world's uniform 5-55 dB put as many takes at 5-15 dB as at 35-45, and its noise hid
#   world 6's harmonic comb (docs/results/real_voices.md, world 6). Per take, from levels instead
#   (``_level_snr``): the voice's level at 1 m ~ N(65, 6) dBA (Pearsons, Bennett & Fidell 1977:
#   casual 55-58, normal 60-62, raised 66-68, loud 75 dBA; laughs, cries and sneezes mostly at
#   raised effort, yawns and sighs casual), raised by the Lombard effect 0.5 dB per dB of noise
#   above 45 dBA (their slope is about 0.6); the phone 0.1-1 m away (log-uniform: held to the mouth
#   to across a table), +20 to 0 dB by the inverse-square law; the room's noise ~ N(42, 6) dBA
#   (occupied homes and offices 35-50 dBA: Pearsons et al. 1977; ANSI S12.60's classrooms <= 35).
#   The SNR is the difference, clipped to 5-55 dB: median about 33 dB, most takes 20-45, the tails
#   to 5 and 55 kept. The corpus's channel (``CHANNEL_RANGES``, the 5-35 dB) is untouched.
# * Articulation. Real spectra change in a correlated way over 30-130 ms (spectral_dynamics.md); the
#   world's tracks moved either in steps with 8 ms edges (world 5's per-call steps), in 15-40 Hz
#   jitter, or slowly. In world 7 the jaw and lips go to a new target at every call, sob, unit,
#   burst and phase boundary, and within longer segments every 100-300 ms (syllable-like, 3-10 /s),
#   the target deviations' sd per take times world 5's strength k (none in its steadier half, so the
#   world keeps spanning world 4's motion on both sides); and the whole articulator track (world
#   6's and these targets) passes through the dynamics of articulators, a critically damped
#   second-order system whose 10-90 % transition takes 40-120 ms per take (formant transitions of 40-120 ms: Kent & Moll 1969; a laugh's jaw opens and closes
#   once per call at 4-5 calls/s, Bachorowski et al. 2001). A sneeze's release is a sweep: the
#   frication moves from the compression posture's narrow, high constriction noise (centre 3-6 kHz)
#   down to the open tract's (1-2 kHz) through the same dynamics, at 0.3-1 of the burst's level
#   times k (``_release_sweep``). Every change is drawn on world 7's own streams (``ARTIC_KEY``),
#   so a world-7 take is its world-6 take (same timing, source, channel but for its SNR) moved.
LEVEL_DBA = (65.0, 6.0)        # the voice at 1 m: mean, sd
NOISE_DBA = (42.0, 6.0)        # the room
LOMBARD = (45.0, 0.5)          # from this noise level, dB of voice per dB of noise
MIC_DISTANCE_M = (0.1, 1.0)    # log-uniform
WORLD7_SNR_DB = (5.0, 55.0)    # the clip bounds (world 4-6's range)
TRANSITION_S = (0.04, 0.12)    # 10-90 % of a critically damped step: 3.36 time constants
HOLD_S = (0.1, 0.3)            # a new target within a long segment after this
TARGET_SD = {"jaw_open": (0.05, 0.25), "lip_stretch": (0.05, 0.25), "lip_round": (0.05, 0.25)}
SWEEP_FROM_HZ = (3000.0, 6000.0)
SWEEP_TO_HZ = (1000.0, 2000.0)
SWEEP_LEVEL = (0.3, 1.0)       # the sweep's band noise, relative to the burst's level
ARTIC_KEY = 0x7A7              # world 7's streams (articulation, sweep, SNR)
# World 8: world 6 heard through world 7's level-based SNR, with the take's vocal effort setting its
# source, and world 7's articulator dynamics only where world 5's mechanisms act.
# * Effort. The voice's level at 1 m that world 7's level model draws for the take (Lombard included)
#   is its effort L, and the speaker's jitter, shimmer and breathiness (world 6's) are multiplied by
#   2 ** (-(L - EFFORT_REF_DBA) / EFFORT_HALVING_DB), clipped to ``EFFORT_FACTOR``: world 6's source at
#   Pearsons' normal effort (60 dBA), halved 20 dB louder, doubled 20 dB softer. Jitter and shimmer
#   fall as loudness rises (Orlikoff & Kahane 1991; Brockmann et al. 2008, soft / normal / loud voice
#   in healthy adults: shimmer about halves from soft to loud, some 20 dB), and louder phonation closes
#   the glottis more completely, with less leakage flow and breath noise (Holmberg, Hillman & Perkell
#   1988); the halving per 20 dB is our reading of those studies. A loud take is so heard at a higher
#   SNR and phonated with a cleaner source, a soft one is noisier and rougher (the rough minority stays).
# * Articulation. World 7 filtered every take's tracks, which lifted the steadiest takes' slow spectral
#   change above world 4's (docs/results/real_voices.md, world 7); in world 8 ``_articulation`` and the
#   sneeze's ``_release_sweep`` act only in takes with k > 0, and the steadier half keeps world 6's
#   tracks (their envelopes' own 10-100 ms ramps).
EFFORT_REF_DBA = 60.0          # Pearsons et al. 1977's normal voice at 1 m
EFFORT_HALVING_DB = 20.0       # the source's perturbation halves per this much more effort
EFFORT_FACTOR = (0.5, 2.0)
# World 9: world 8 with world 5's steady/varied axis on a sneeze's frication too, and breathiness by sex.
# * Steady frication. A turbulent noise's spectrum is set by the constriction and the cavity in front of it
#   (Stevens 1998, Acoustic Phonetics ch. 8; Shadle 1985), so a held posture gives a stationary noise
#   spectrum, as a sustained fricative has. World 5's steadier half (k < 0) steadied only voicing, which left
#   a sneeze (mostly frication) at world 4's motion. In a world-9 sneeze with k < 0, over each burst and its
#   tail the articulators and the aspiration-to-frication ratio are blended by -k towards their
#   level-weighted means over that burst (``_steady_frication``): the noise's shape holds while its level
#   rises and falls. k > 0 sneezes are world 8's (world 5's release and turbulence and world 7's sweep
#   already scale with k).
# * Breathiness. Healthy women's voices commonly close the glottis incompletely (a posterior glottal chink:
#   Soedersten & Lindestad 1990) and carry more aspiration noise than men's (Klatt & Klatt 1990; Hanson
#   1997); breathiness lowers the cepstral peak prominence, its best single acoustic correlate (Hillenbrand,
#   Cleveland & Erickson 1994). World 6's modal speakers draw 0-0.2 whatever their sex; world 9's map the
#   same draw into ``MODAL_BREATHINESS_9`` by group (children with women: incomplete closure is common in
#   children too, our reading). The direction is the literature's, the magnitudes our assumption; the rough
#   minority is unchanged. Yawns and cries are left breathy: a yawn's expiration is a sigh (Provine 1986;
#   the voice therapists' yawn-sigh gives relaxed, breathy-onset phonation), and sad, crying voices are lax
#   and breathy (Scherer 1986).
MODAL_BREATHINESS_9 = {"male": (0.0, 0.15), "female": (0.05, 0.25), "child": (0.05, 0.25)}
STEADY_TAIL_FLOOR = 0.01  # a burst's tail ends where its noise falls below this fraction of its peak
# World 10: world 9 with laughs timed as the literature has them (W's realism criterion, session 22: worlds
# 4-9 laugh at 2.9-3.1 calls/s as heard, 3.2-3.3 s a laugh, where the literature has ~4.7 /s and short bouts).
# * Staccato notes. Laugh notes last ~75 ms and recur every ~210 ms (Provine & Yong 1991); calls ~0.1 s
#   (Bachorowski, Smoski & Owren 2001, our recollection). World 4's call sounded its 'h' (15-60 ms) and then
#   35-75 % of its period, so the dip between calls was short and a room filled it. A world-10 call sounds
#   for a note (to its fall's -6 dB point, where a spectrogram's note ends) drawn per take in ``LAUGH_NOTE_S``,
#   x ``LAUGH_NOTE_JITTER`` per call, at most ``LAUGH_NOTE_MAX`` of the call's period; a voiced call's 'h'
#   at most ``LAUGH_H_MAX`` of its note (a "ha" is mostly vowel: our reading, no source for the share).
# * Short bouts. Bouts hold ~3.4 calls on average (Bachorowski et al. 2001, our recollection), skewed to few:
#   world 4's uniform 1-12 draw mapped through the quantiles of a geometric law of mean ``LAUGH_CALLS_MEAN``.
# The speaker's laugh rate (3.5-6 /s), the bouts, inhalations, f0 and call kinds are world 9's; the new draws
# come from their own stream (``TIMING_KEY``).
LAUGH_NOTE_S = (0.05, 0.13)
LAUGH_NOTE_JITTER = (0.85, 1.15)
LAUGH_NOTE_MAX = 0.6
LAUGH_H_MAX = 0.25
LAUGH_CALLS_MEAN = 3.4
TIMING_KEY = 0x10A
# World 11: world 10 with the room heard from where the microphone is. Since world 7 a take draws the
# microphone's distance d for its SNR, but its room's direct-to-reverberant ratio was still the corpus's,
# whatever d. In a room the reverberant field is about uniform while the direct sound falls 6 dB per doubling
# of distance, so DRR = 20 log10(r_c / d) with the reverberation radius r_c = 0.057 sqrt(gamma V / T60)
# (Kuttruff, Room Acoustics; Sabine's diffuse field): the room's volume V per take in ``ROOM_VOLUME_M3``
# (bedrooms to living rooms and offices: our assumption), the mouth's directivity gamma
# ``MOUTH_DIRECTIVITY`` (~3 dB more forward, where a held phone is: our reading of Flanagan 1960 and
# Chu & Warnock 2002), clipped to ``WORLD11_DRR_DB``. A phone 10 cm from the mouth hears much less room
# than one at 1 m. Every action alike; the rest of the chain is world 7-10's.
ROOM_VOLUME_M3 = (20.0, 150.0)  # log-uniform
MOUTH_DIRECTIVITY = 2.0
WORLD11_DRR_DB = (-5.0, 25.0)
ROOM_KEY = 0x11B
AGC_KEY, NS_KEY, OPUS_KEY = 0xA6C, 0x5E5, 0x0E5  # the capture's streams (``world_take``'s ``capture``)
# World 12: world 11 with a steady vowel core in every voiced laugh note (W, session 22, round 3).
# * A note is one expiratory pulse through an adducted glottis (Filippelli et al. 2001; Ruch & Ekman 2001),
#   with a burst of laryngeal adductor activity per note and abduction between notes (Luschei et al. 2006), so
#   its voicing starts and stops within a few glottal cycles: at a laugh's 200-400 Hz, 2-4 cycles ~ 10 ms (our
#   estimate; no source gives a ramp time). World 10's note spent a 15 ms attack and half a 40 ms fall (world
#   4's ramps, sized for legato calls), leaving ~20 ms of full voicing in a 75 ms note; the note's length to its
#   fall's -6 dB point is unchanged.
# * Within a note f0 moves no faster than a larynx can move it: the maximum mean speed of an excursion of d
#   semitones is a + b d st/s (Xu & Sun 2002, JASA 111:1399: ~10.8 + 5.6 d for rises, ~8.9 + 6.2 d for falls,
#   our recollection of their regressions), so over a voiced span T at most d = a T / (1 - b T) (T < 1 / b).
LAUGH_VOICE_ATTACK_S = 0.010
LAUGH_VOICE_RELEASE_S = 0.010
PITCH_SPEED_RISE = (10.8, 5.6)  # (a st/s, b /s): Xu & Sun 2002
PITCH_SPEED_FALL = (8.9, 6.2)
# Speech (the classifier's ``other``: a person talking near the microphone). Syllable rates of
# read and conversational speech are 3-7 /s (Jacewicz, Fox & Wei 2010: 4-6 /s on average across
# dialects and ages; Pellegrino, Coupe & Marsico 2011: 5-8 /s across languages in read speech);
# phrases (breath groups) mostly 1-4 s between pauses of 0.2-1 s (Goldman-Eisler 1968:
# pauses >= 250 ms at phrase boundaries); f0 starts a phrase 0-30 % above the speaker's modal
# f0 and declines 10-30 % across it (declination: 't Hart, Collier & Cohen 1990), with accents
# and a final fall; most syllables open with a consonant, CVC ones close with one. Stop bursts
# 5-30 ms, voice onset times 0-80 ms (Lisker & Abramson 1964); fricative noise from 1.5 kHz up.
SPEECH_RANGES: dict[str, tuple[float, float]] = {
    "syllable_rate": (3.0, 7.0), "phrase_s": (1.0, 4.0), "pause_s": (0.2, 1.0),
    "f0_start": (1.0, 1.3), "declination": (0.1, 0.3), "p_onset": (0.8, 0.8), "p_coda": (0.35, 0.35),
}
SPEECH_BURST_S = (0.005, 0.03)
SPEECH_VOT_S = (0.0, 0.08)
SPEECH_FRICATION_LOW_HZ = (1500.0, 4000.0)
SPEECH_KEY = 0x5EEC  # speech's random streams, apart from the actions' (0-3)


@dataclass(frozen=True)
class Speaker:
    """The voice traits ``nsa.corpus.voice.synthesize`` reads, plus phonation and laugh rate."""

    sid: str
    group: str          # "child", "female" or "male"
    f0: float
    vtl_cm: float
    jitter: float
    shimmer: float
    breathiness: float
    loudness: float
    open_q: float
    close_q: float
    laugh_rate: float

    def to_dict(self) -> dict:
        return asdict(self)


def sample_speaker(index: int, seed: int = 0, version: int = WORLD_VERSION) -> Speaker:
    """Speaker ``index`` of world ``seed`` (seeded by both alone: a smaller world is a prefix);
    from ``version`` 6 on with a normal voice source (``MODAL_SOURCE``, ``P_ROUGH`` of them
    ``ROUGH_SOURCE``), every other trait the same."""
    rng = np.random.default_rng([seed, index, 0x3071D])
    r = SPEAKER_RANGES
    u = lambda key: float(rng.uniform(*r[key]))  # noqa: E731
    group = "child" if rng.random() < P_CHILD else ("female" if rng.random() < 0.5 else "male")
    jitter = float(np.exp(rng.uniform(*np.log(r["jitter"]))))  # log-uniform: most voices are smooth
    spk = Speaker(f"W{index + 1:03d}", group, u(f"{group}_f0"), u(f"{group}_vtl_cm"), jitter,
                  u("shimmer"), u("breathiness"), u("loudness"), u("open_q"), u("close_q"), u("laugh_rate"))
    if version < 6:
        return spk
    src_rng = np.random.default_rng([seed, index, 0x3071D, SOURCE_KEY])
    src = ROUGH_SOURCE if src_rng.random() < P_ROUGH else MODAL_SOURCE
    log_u = lambda key: float(np.exp(src_rng.uniform(*np.log(src[key]))))  # noqa: E731
    spk = replace(spk, jitter=log_u("jitter"), shimmer=log_u("shimmer"),
                  breathiness=float(src_rng.uniform(*src["breathiness"])))
    if version >= 9 and src is MODAL_SOURCE:  # the same draw, mapped into the group's range
        (lo6, hi6), (lo, hi) = MODAL_SOURCE["breathiness"], MODAL_BREATHINESS_9[spk.group]
        spk = replace(spk, breathiness=lo + (hi - lo) * (spk.breathiness - lo6) / (hi6 - lo6))
    return spk


def _f0_cap(spk: Speaker) -> float:
    return MAX_F0_HZ / spk.f0


def _call(s: Script, rng: np.random.Generator, kind: str, on: float, period: float, amp: float,
          f0: float, smile: float, note: float | None = None, core: bool = False) -> None:
    """One laugh call starting at ``on``: voiced 'h'+vowel, unvoiced 'h' or a snort; ``note``: world 10's
    sounding length (to the -6 dB point of the call's fall) instead of world 4's share of the period;
    ``core``: world 12's voicing ramps (``LAUGH_VOICE_ATTACK_S``, ``LAUGH_VOICE_RELEASE_S``) in a voiced note."""
    t = s.t
    # each kind's sound falls over this much after ``off``; a world-10 note ends half-way down it
    fall = {"voiced": 0.04, "unvoiced": 0.05}.get(kind, 0.03)
    attack = 0.015
    if core and note is not None and kind == "voiced":
        attack, fall = LAUGH_VOICE_ATTACK_S, LAUGH_VOICE_RELEASE_S
    if kind == "voiced":
        h = rng.uniform(0.015, 0.06)
        off = on + h + rng.uniform(0.35, 0.75) * period
        if note is not None:
            h = min(h, LAUGH_H_MAX * note)
            off = on + max(note - fall / 2, h + 0.01)
        s.add("aspiration", rng.uniform(0.4, 0.9) * amp * env(t, on, on + h, 0.01, 0.03))
        v = amp * env(t, on + h, off, attack, fall)
        s.hold_max("voicing", v)
        contour = f0 * (1.0 + rng.uniform(-0.12, 0.06) * np.clip((t - on) / period, 0, 1))
        s.tracks["f0_rel"] = np.where(v > 1e-3, contour, s.tracks["f0_rel"])
        s.hold_max("jaw_open", rng.uniform(0.3, 0.7) * amp * env(t, on, off - 0.02, 0.05, 0.06))
    elif kind == "unvoiced":
        off = on + rng.uniform(0.3, 0.7) * period if note is None else on + max(note - fall / 2, 0.01)
        s.add("aspiration", rng.uniform(0.5, 1.0) * amp * env(t, on, off, 0.015, fall))
        s.hold_max("jaw_open", rng.uniform(0.2, 0.5) * amp * env(t, on, off, 0.04, 0.05))
    else:  # snort: a short closed-mouth noise burst
        off = on + rng.uniform(0.25, 0.5) * period if note is None else on + max(note - fall / 2, 0.01)
        s.add("aspiration", rng.uniform(0.5, 1.0) * amp * env(t, on, off, 0.008, fall))
        s.hold_max("lip_round", rng.uniform(0.2, 0.5) * env(t, on, off, 0.02, 0.03))
    s.hold_max("lip_corner_pull", smile * env(t, on - 0.05, off, 0.05, 0.1))


def _short_bout(u: int, top: int = 12) -> int:
    """World 10's calls per bout: world 4's uniform draw ``u`` in 1..``top`` through the quantiles of a
    geometric law of mean ``LAUGH_CALLS_MEAN`` (at most ``top``)."""
    q = (u - 0.5) / top
    return min(top, 1 + int(np.log1p(-q) / np.log1p(-1.0 / LAUGH_CALLS_MEAN)))


def laugh(spk: Speaker, rng: np.random.Generator, lead: float, trail: float,
          timing: np.random.Generator | None = None, core: bool = False) -> Script:
    """A laugh episode; ``timing``: world 10's stream (staccato notes, short bouts); ``core``: world 12's
    voicing ramps in its voiced notes (``_call``)."""
    n_bouts = int(rng.choice([1, 1, 1, 2, 2, 3]))
    bouts = []
    t_cur = lead
    note_s = None if timing is None else float(timing.uniform(*LAUGH_NOTE_S))
    for b in range(n_bouts):
        n_calls = int(rng.integers(1, 13))
        if timing is not None:
            n_calls = _short_bout(n_calls)
        rate = spk.laugh_rate * rng.uniform(0.85, 1.15)
        kind = str(rng.choice(["voiced", "unvoiced", "snort"], p=[0.55, 0.3, 0.15]))
        periods = rng.normal(1.0, 0.1, n_calls).clip(0.75, 1.3) / rate
        bouts.append((t_cur, kind, periods))
        t_cur += periods.sum()
        if b < n_bouts - 1 or rng.random() < 0.6:  # an inhalation between bouts, often at the end
            t_cur += rng.uniform(0.2, 0.7)
    s = _new(t_cur + 0.1 + trail)
    t = s.t
    smile = rng.uniform(0.5, 1.0)
    f0_start = min(rng.uniform(1.1, 2.4), _f0_cap(spk))
    for b, (start, kind, periods) in enumerate(bouts):
        decay = rng.uniform(0.75, 1.02)
        drift = rng.uniform(0.93, 1.02)
        on = start
        for i, p in enumerate(periods):
            call_kind = kind if rng.random() < 0.85 else str(rng.choice(["voiced", "unvoiced"]))
            note = None if timing is None or note_s is None else \
                min(note_s * float(timing.uniform(*LAUGH_NOTE_JITTER)), LAUGH_NOTE_MAX * p)
            _call(s, rng, call_kind, on, p, min(1.0, decay ** i * rng.uniform(0.8, 1.1)),
                  min(f0_start * drift ** i, _f0_cap(spk)), smile, note, core)
            s.events.append((f"call:{call_kind}", float(on), float(on + p)))
            on += p
        if on < s.duration - trail - 0.15:
            i_len = rng.uniform(0.15, 0.6)
            s.add("inhale", _inspiration(rng) * env(t, on + 0.03, on + i_len, 0.04, 0.08))
            if rng.random() < 0.2:  # a voiced ingressive gasp
                v = rng.uniform(0.15, 0.35) * env(t, on + 0.05, on + 0.05 + 0.5 * i_len, 0.03, 0.05)
                s.hold_max("voicing", v)
                s.tracks["f0_rel"] = np.where(v > 1e-3, min(1.5 * f0_start, _f0_cap(spk)), s.tracks["f0_rel"])
            s.events.append(("inhale", float(on), float(on + i_len)))
    return s


def cry(spk: Speaker, rng: np.random.Generator, lead: float, trail: float) -> Script:
    n_units = int(rng.integers(2, 8))
    kinds = rng.choice(["sob", "sobs", "wail", "whimper"], n_units, p=[0.35, 0.25, 0.25, 0.15])
    trains = [(int(rng.integers(3, 9)), float(rng.uniform(*SOB_RATE_HZ))) if k == "sobs" else (0, 0.0) for k in kinds]
    lens = np.array([rng.uniform(0.15, 0.6) if k == "sob" else rng.uniform(0.6, 2.0) if k == "wail"
                     else n / rate if k == "sobs" else rng.uniform(0.2, 0.5) for k, (n, rate) in zip(kinds, trains)])
    gaps = rng.uniform(0.1, 1.0, n_units)
    starts = lead + np.cumsum(np.r_[0.0, (lens + gaps)[:-1]])
    s = _new(starts[-1] + lens[-1] + gaps[-1] + trail)
    t = s.t
    sad = env(t, lead - 0.2, s.duration - trail, 0.3, 0.3)
    s.hold_max("lip_corner_depress", rng.uniform(0.4, 0.95) * sad)
    f0_base = rng.uniform(1.0, 1.9)
    tremor = 1 + rng.uniform(0.03, 0.12) * np.sin(2 * np.pi * rng.uniform(4.0, 9.0) * t + rng.uniform(0, 6.3))
    breathy = rng.uniform(0.1, 0.6)  # a crying voice is breathy, some very
    for kind, on, ln, gap, (n_sobs, rate) in zip(kinds, starts, lens, gaps, trains):
        a = rng.uniform(0.25, 0.6) if kind == "whimper" else rng.uniform(0.5, 1.0)
        # each unit its own register and vowel: a crying voice breaks, jumps and changes shape
        f0 = min(f0_base * rng.uniform(0.8, 1.5) * (1.3 if kind == "whimper" else 1.0), _f0_cap(spk))
        unit = env(t, on - 0.03, on + ln, 0.03, 0.05)
        s.hold_max("lip_round", rng.uniform(0.0, 0.6) * unit)
        s.hold_max("lip_corner_pull", rng.uniform(0.0, 0.4) * unit)
        if kind == "sobs":  # each sob a gasp, then a short voiced or breathy exhalation with a falling f0
            for k in range(n_sobs):
                s_on = on + k / rate
                g_len = rng.uniform(0.04, 0.12)
                s.add("inhale", _inspiration(rng, GASP_DB) * env(t, s_on, s_on + g_len, 0.01, 0.03))
                x_on, x_len = s_on + g_len, min(rng.uniform(0.08, 0.25), 0.9 / rate - g_len)
                v = a * rng.uniform(0.6, 1.0) * env(t, x_on, x_on + x_len, 0.015, 0.04)
                fall = rng.uniform(0.05, 0.3) * np.clip((t - x_on) / x_len, 0, 1)
                if rng.random() < 0.7:
                    s.hold_max("voicing", v)
                    s.tracks["f0_rel"] = np.where(v > 1e-3, f0 * tremor * (1 - fall), s.tracks["f0_rel"])
                s.add("aspiration", (breathy + 0.3) * v)
                s.hold_max("jaw_open", rng.uniform(0.2, 0.5) * a * env(t, x_on - 0.02, x_on + x_len, 0.03, 0.05))
                s.events.append(("sob", float(s_on), float(x_on + x_len)))
        else:
            v = a * env(t, on, on + ln, rng.uniform(0.02, 0.1), rng.uniform(0.05, 0.2))
            s.hold_max("voicing", v)
            fall = rng.uniform(0.0, 0.25) * np.clip((t - on) / ln, 0, 1)
            s.tracks["f0_rel"] = np.where(v > 1e-3, f0 * tremor * (1 - fall), s.tracks["f0_rel"])
            s.add("aspiration", (0.5 if kind == "whimper" else breathy) * v)
            s.hold_max("jaw_open", rng.uniform(0.2, 0.6) * a * env(t, on - 0.02, on + ln - 0.03, 0.06, 0.1))
            s.events.append((str(kind), float(on), float(on + ln)))
        s.hold_max("lip_stretch", rng.uniform(0.2, 0.6) * a * env(t, on, on + ln, 0.06, 0.1))
        g_on = on + ln + rng.uniform(0.02, 0.1)
        for _ in range(int(rng.integers(1, 4))):  # stuttered gasps, or sniffs
            g_len = rng.uniform(0.05, 0.25)
            if g_on + g_len > on + ln + gap:
                break
            sniff = rng.random() < 0.3
            s.add("inhale", _inspiration(rng, GASP_DB) * env(t, g_on, g_on + g_len, 0.015, 0.04))
            if sniff:  # through the nose: the lips closed, a narrower, noisier tract
                s.hold_max("lip_round", 0.6 * env(t, g_on - 0.02, g_on + g_len, 0.02, 0.03))
            s.events.append(("sniff" if sniff else "gasp", float(g_on), float(g_on + g_len)))
            g_on += g_len + rng.uniform(0.02, 0.08)
    return s


def _one_sneeze(s: Script, rng: np.random.Generator, spk: Speaker, start: float, build: float,
                burst: float, tail: float) -> None:
    t = s.t
    if build > 0:  # the 'ah-ah' inhale: 0-3 rising voiced syllables on an ingressive breath
        n_ah = int(rng.integers(0, 4))
        ramp = np.clip((t - start) / build, 0, 1) * (t < start + build)
        s.add("inhale", _inspiration(rng) * ramp)
        s.hold_max("jaw_open", rng.uniform(0.3, 0.6) * ramp)
        seg = build / max(n_ah, 1)
        for i in range(n_ah):
            on = start + i * seg
            v = rng.uniform(0.1, 0.5) * (i + 1) / n_ah * env(t, on + 0.03, on + seg - 0.05, 0.04, 0.05)
            s.hold_max("voicing", v)
            s.tracks["f0_rel"] = np.where(v > 1e-3, min(rng.uniform(1.0, 1.6), _f0_cap(spk)), s.tracks["f0_rel"])
            s.events.append(("ah", float(on), float(on + seg)))
    b_on = start + build + (rng.uniform(0.03, 0.2) if build > 0 else 0.0)  # the glottis closed: compression
    stifled = rng.random() < 0.15
    bt = env(t, b_on, b_on + burst * 0.5, 0.01, burst * 0.6)
    s.add("frication", (rng.uniform(0.25, 0.5) if stifled else rng.uniform(0.6, 1.0)) * bt)
    s.add("aspiration", rng.uniform(0.2, 0.6) * bt)
    if rng.random() < 0.6:  # a voiced 'choo'
        v = rng.uniform(0.2, 0.6) * env(t, b_on + 0.01, b_on + burst, 0.02, 0.06)
        s.hold_max("voicing", v)
        s.tracks["f0_rel"] = np.where(v > 1e-3, min(rng.uniform(1.0, 1.8), _f0_cap(spk)), s.tracks["f0_rel"])
    s.tracks["jaw_open"] *= 1 - env(t, b_on - 0.04, s.duration, 0.04, 0.1)
    s.hold_max("jaw_open", (0.05 if stifled else rng.uniform(0.1, 0.4)) * env(t, b_on, b_on + burst, 0.02, 0.08))
    s.hold_max("lip_round", rng.uniform(0.2, 0.6) * env(t, b_on, b_on + burst, 0.02, 0.08))
    s.add("aspiration", rng.uniform(0.1, 0.35) * env(t, b_on + burst, b_on + burst + 0.01, 0.01, tail))
    s.events.append(("burst", float(b_on), float(b_on + burst)))


def sneeze(spk: Speaker, rng: np.random.Generator, lead: float, trail: float) -> Script:
    n = 2 if rng.random() < 0.15 else 1
    parts = []
    t_cur = lead
    for k in range(n):
        build = rng.uniform(0.15, 1.0) if rng.random() < 0.6 else 0.0
        burst, tail = rng.uniform(0.05, 0.3), rng.uniform(0.05, 0.4)
        parts.append((t_cur, build, burst, tail))
        t_cur += build + 0.2 + burst + tail + (rng.uniform(0.3, 1.2) if k < n - 1 else 0.0)
    s = _new(t_cur + trail)
    for start, build, burst, tail in parts:
        _one_sneeze(s, rng, spk, start, build, burst, tail)
    return s


def yawn(spk: Speaker, rng: np.random.Generator, lead: float, trail: float) -> Script:
    # Phases after Barbizet (1958) and Provine (1986): a long inspiration, a brief acme, a faster
    # expiration (the whole act about 6 s on average; YAWN_PHASES_S). The inspiration is flow
    # noise well below the expiration's phonation (INSPIRATION_DB), so what a microphone hears of
    # most yawns is the acme and the expiration.
    r = YAWN_PHASES_S
    inhale, peak, exhale = (float(rng.uniform(*r[k])) for k in ("inhale", "acme", "exhale"))
    ex_on = lead + inhale + peak
    s = _new(ex_on + exhale + trail)
    t = s.t
    stifled = rng.random() < 0.2  # mouth kept (nearly) closed: a hummed, quieter yawn
    wide = rng.uniform(0.2, 0.4) if stifled else rng.uniform(0.7, 1.0)
    loud = rng.uniform(0.3, 0.6) if stifled else 1.0
    s.hold_max("jaw_open", wide * env(t, lead, ex_on + 0.6 * exhale, inhale, 0.4 * exhale + 0.2))
    s.hold_max("lip_stretch", rng.uniform(0.1, 0.5) * env(t, lead, ex_on + exhale, inhale, 0.3))
    if stifled:
        s.hold_max("lip_round", rng.uniform(0.4, 0.8) * env(t, lead, ex_on + exhale, 0.3, 0.3))
    s.add("inhale", _inspiration(rng, YAWN_INSPIRATION_DB) * env(t, lead + 0.05, ex_on - 0.05, rng.uniform(0.1, 0.6), 0.2))
    if rng.random() < 0.25:  # voiced ingressive: a squeak rising to the acme
        v = loud * rng.uniform(0.1, 0.4) * env(t, lead + 0.3 * inhale, lead + inhale, 0.2, 0.2)
        s.hold_max("voicing", v)
        rise = np.clip((t - lead - 0.3 * inhale) / (0.7 * inhale), 0, 1)
        s.tracks["f0_rel"] = np.where(v > 1e-3, min(rng.uniform(1.0, 1.8), _f0_cap(spk)) * (0.85 + 0.15 * rise),
                                      s.tracks["f0_rel"])
    f0_top = min(rng.uniform(0.9, 1.8), _f0_cap(spk))
    if rng.random() < 0.35 and peak > 0.2:  # a held 'aaah' at the acme
        v = loud * rng.uniform(0.2, 0.6) * env(t, lead + inhale, ex_on, 0.1, 0.1)
        s.hold_max("voicing", v)
        s.tracks["f0_rel"] = np.where(v > 1e-3, f0_top, s.tracks["f0_rel"])
    frac = np.clip((t - ex_on) / exhale, 0, 1)
    # The expiration is the lungs' passive recoil from full: the driving pressure, and with it
    # loudness and f0, decays about exponentially with the respiratory system's time constant
    # (resistance x compliance: a few tenths of a second, longer with the braking phonation adds;
    # RECOIL_TAU_S), loudest at its start.
    tau = float(rng.uniform(*RECOIL_TAU_S))
    ex = env(t, ex_on, ex_on + exhale, rng.uniform(0.03, 0.2), rng.uniform(0.2, 0.6)) \
        * np.exp(-np.clip(t - ex_on, 0, None) / tau)
    if rng.random() < 0.65:  # voiced: falling, or rising to an early hump then falling; sometimes creak
        # phonation stops when the pressure falls below its threshold; the breath goes on
        v = loud * rng.uniform(0.3, 0.9) * ex * (ex > rng.uniform(0.05, 0.3))
        s.hold_max("voicing", v)
        fall = rng.uniform(0.2, 0.55)
        if rng.random() < 0.4:
            hump = rng.uniform(0.1, 0.4)
            shape = np.where(frac < hump, frac / hump, 1 - (frac - hump) / (1 - hump))
            f0 = f0_top * (1 - fall + fall * shape) * (1 + rng.uniform(0.05, 0.25) * (frac < hump))
        else:
            f0 = f0_top * (1 - fall * frac)
        if rng.random() < 0.3:
            f0 = np.where(frac > 0.7, rng.uniform(0.35, 0.6), f0)
        s.tracks["f0_rel"] = np.where(v > 1e-3, np.minimum(f0, _f0_cap(spk)), s.tracks["f0_rel"])
        s.add("aspiration", loud * rng.uniform(0.1, 0.5) * ex)
    else:  # a breathy sigh
        s.add("aspiration", loud * rng.uniform(0.3, 0.7) * ex)
    s.hold_max("lip_round", rng.uniform(0.1, 0.45) * frac * ex)
    s.events += [("inhale", float(lead), float(lead + inhale)), ("exhale", float(ex_on), float(ex_on + exhale))]
    return s


def _syllable_part(s: Script, rng: np.random.Generator, kind: str, on: float, dur: float, amp: float) -> float:
    """One consonant of ``kind`` from ``on`` (s) for about ``dur``; returns where it ends."""
    t = s.t
    if kind == "stop":  # closure (silence), release burst, then aspiration (voice onset time)
        closure = dur * rng.uniform(0.5, 0.8)
        b_on = on + closure
        burst = rng.uniform(*SPEECH_BURST_S)
        s.add("frication", amp * rng.uniform(0.3, 0.7) * env(t, b_on, b_on + burst, 0.002, 0.01))
        vot = rng.uniform(*SPEECH_VOT_S)
        s.add("aspiration", amp * rng.uniform(0.2, 0.6) * env(t, b_on, b_on + burst + vot, 0.005, 0.02))
        s.events.append(("stop", float(on), float(b_on + burst + vot)))
        return b_on + burst + vot
    if kind == "fricative":
        s.add("frication", amp * rng.uniform(0.2, 0.6) * env(t, on, on + dur, 0.02, 0.02))
        if rng.random() < 0.4:  # voiced: [v], [z]
            s.hold_max("voicing", 0.3 * amp * env(t, on, on + dur, 0.02, 0.02))
        s.events.append(("fricative", float(on), float(on + dur)))
        return on + dur
    # a nasal or approximant: voiced, quieter, the mouth nearly closed
    s.hold_max("voicing", amp * rng.uniform(0.3, 0.6) * env(t, on, on + dur, 0.015, 0.015))
    s.hold_max("lip_round", rng.uniform(0.0, 0.6) * env(t, on, on + dur, 0.02, 0.02))
    s.events.append(("sonorant", float(on), float(on + dur)))
    return on + dur


def speech(spk: Speaker, rng: np.random.Generator, lead: float, trail: float) -> Script:
    # Phrases of CV/CVC syllables (SPEECH_RANGES); per syllable a vowel target (jaw, spread,
    # round), an onset consonant in most and a coda in some; f0 declines over each phrase with
    # accents on some syllables and a final fall.
    r = SPEECH_RANGES
    rate = float(rng.uniform(*r["syllable_rate"]))
    phrases: list[tuple[float, np.ndarray]] = []
    t_cur = lead
    for _ in range(int(rng.integers(1, 3))):  # one or two phrases: an utterance a detector keeps whole
        length = float(rng.uniform(*r["phrase_s"]))
        durs = rng.uniform(0.7, 1.3, max(2, int(round(length * rate)))) / rate
        phrases.append((t_cur, durs))
        t_cur += float(durs.sum()) + float(rng.uniform(*r["pause_s"]))
    s = _new(t_cur + trail)
    t = s.t
    for start, durs in phrases:
        end = start + float(durs.sum())
        top, fall = float(rng.uniform(*r["f0_start"])), float(rng.uniform(*r["declination"]))
        on = start
        for d in durs:
            amp = float(rng.uniform(0.6, 1.0))
            v_on = on
            if rng.random() < r["p_onset"][0]:
                kind = str(rng.choice(["stop", "fricative", "sonorant"], p=[0.45, 0.35, 0.2]))
                v_on = _syllable_part(s, rng, kind, on, d * rng.uniform(0.2, 0.4), amp)
            coda = rng.random() < r["p_coda"][0]
            v_off = on + d * (rng.uniform(0.7, 0.85) if coda else 1.0)
            v = amp * env(t, v_on, v_off, 0.015, 0.025)
            s.hold_max("voicing", v)
            frac = np.clip((t - start) / (end - start), 0, 1)
            accent = rng.uniform(1.05, 1.3) if rng.random() < 0.3 else 1.0
            f0 = top * (1 - fall * frac) * accent * (1 - 0.1 * (frac > 0.85) * (frac - 0.85) / 0.15)
            s.tracks["f0_rel"] = np.where(v > 1e-3, np.minimum(f0, _f0_cap(spk)), s.tracks["f0_rel"])
            art = env(t, v_on - 0.02, v_off, 0.03, 0.03)
            s.hold_max("jaw_open", rng.uniform(0.1, 0.9) * art)
            s.hold_max(str(rng.choice(["lip_corner_pull", "lip_round", "lip_stretch"])), rng.uniform(0.0, 0.8) * art)
            s.events.append(("vowel", float(v_on), float(v_off)))
            if coda:
                _syllable_part(s, rng, str(rng.choice(["stop", "fricative", "sonorant"])), v_off, on + d - v_off, amp)
            on += d
        if end < s.duration - trail - 0.1:
            s.add("inhale", _inspiration(rng) * env(t, end + 0.05, end + 0.3, 0.05, 0.05))
    return s


def _inspiration(rng: np.random.Generator, db: tuple[float, float] | None = None) -> float:
    """The ``inhale`` track's amplitude for an inspiration ``db`` (default ``INSPIRATION_DB``)
    below the same take's phonation: the synthesiser's inhale source at amplitude 0.6 sits
    within about 10 dB of a voiced vowel at the same amplitude (-11 to +3 dB over four world
    speakers in the front end's band), and its level is linear in the amplitude."""
    lo, hi = db or INSPIRATION_DB
    return 0.6 * 10 ** (float(rng.uniform(lo, hi)) / 20)


WORLD_SCRIPTS = {"laugh": laugh, "cry": cry, "sneeze": sneeze, "yawn": yawn, "speech": speech}


def world_take(index: int, action: str, take: int = 1, seed: int = 0, sr: int = WORLD_SR,
               channel: bool = True, version: int = WORLD_VERSION,
               capture: Capture = NO_CAPTURE) -> tuple[np.ndarray, dict]:
    """(audio (n,) float32 at ``sr``, info) of speaker ``index``'s ``take`` of ``action``: the
    sound between ``lead_s`` and ``trail_s`` of room noise (so the front end's floor tracker
    has quiet to learn from), through a random recording channel unless ``channel=False``; in
    world ``version`` (``WORLD_VERSIONS``: 5 adds ``_spectral_motion`` to the same take, 6 also
    gives the speaker a normal voice source, ``sample_speaker``, and the voicing of laughs, cries
    and yawns less breath noise, ``_clearer_voicing``; 7 also draws the channel's SNR from sound
    levels, ``_level_snr``, and moves the articulators with their dynamics, ``_articulation`` and
    ``_release_sweep``; 8 is 6 with 7's SNR, the source at the take's vocal effort, ``_effort_source``,
    and 7's articulator dynamics only in takes where world 5's k > 0; 9 is 8 with a steady frication in
    sneezes where k < 0, ``_steady_frication``, and breathiness by sex, ``MODAL_BREATHINESS_9``; 10 is 9 with
    laughs of staccato notes in short bouts, ``laugh``'s ``timing``; 11 is 10 with the room's direct-to-
    reverberant ratio from the microphone's distance, ``_room_drr``; 12 is 11 with a steady vowel core in voiced
    laugh notes, ``_call``'s ``core`` and ``_pitch_speed_limit``). ``capture``: the odds that a
    channelled take's capture also ran a phone's automatic gain control, noise suppression or Opus
    (``nsa.corpus.capture``; each drawn on its own stream, so at 0 the take is as before and at 1
    every take gets the stage it got at 0.5)."""
    if version not in WORLD_VERSIONS:
        raise ValueError(f"voice world version {version!r}: expected one of {WORLD_VERSIONS}")
    return _render(index, action, ACTIONS.index(action), take, seed, sr, channel, version, capture)


def world_speech(index: int, take: int = 1, seed: int = 0, sr: int = WORLD_SR,
                 channel: bool = True) -> tuple[np.ndarray, dict]:
    """``world_take`` of speaker ``index`` talking (``speech``): a non-target sound, for the
    classifier's ``other`` (its own random streams: the action takes do not change)."""
    return _render(index, "speech", SPEECH_KEY, take, seed, sr, channel)


def _render(index: int, kind: str, key: int, take: int, seed: int, sr: int,
            channel: bool, version: int = WORLD_VERSION, capture: Capture = NO_CAPTURE) -> tuple[np.ndarray, dict]:
    spk = sample_speaker(index, seed, version)
    rng = np.random.default_rng([seed, index, key, take, 0x3071D])
    lead, trail = (float(rng.uniform(*SPEAKER_RANGES[k])) for k in ("lead_s", "trail_s"))
    script = (laugh(spk, rng, lead, trail, np.random.default_rng([seed, index, key, take, TIMING_KEY]), version >= 12)
              if kind == "laugh" and version >= 10 else WORLD_SCRIPTS[kind](spk, rng, lead, trail))
    motion = None
    if kind != "speech":  # speech draws its own vowel per syllable
        _vary_vowel(script, rng)
        if version >= 5:
            motion = _spectral_motion(script, kind, spk, np.random.default_rng([seed, index, key, take, MOTION_KEY]),
                                      version)
        if version >= 9 and kind == "sneeze" and (motion or 0.0) < 0:
            _steady_frication(script, -(motion or 0.0))
        if version >= 6 and kind in CLEAR_ACTIONS:
            _clearer_voicing(script, np.random.default_rng([seed, index, key, take, CLEAR_KEY]))
        if version == 7 or (version >= 8 and (motion or 0.0) > 0):
            _articulation(script, np.random.default_rng([seed, index, key, take, ARTIC_KEY]), max(motion or 0.0, 0.0))
        if version >= 8:  # the effort of the level world 7's channel draws its SNR from (the same stream)
            spk = _effort_source(spk, _levels(np.random.default_rng([seed, index, key, take, ARTIC_KEY, 2]))[0])
        if version >= 12 and kind == "laugh":
            _pitch_speed_limit(script)
    band = (float(rng.uniform(*FRICATION_LOW_HZ)), float(rng.uniform(*FRICATION_HIGH_HZ)))
    if kind == "speech":  # fricatives and bursts: [f]/[s]/[sh]-like bands, not a sneeze's
        band = (float(rng.uniform(*SPEECH_FRICATION_LOW_HZ)), float(rng.uniform(*FRICATION_HIGH_HZ)))
    # An FFT-friendly length (a little more trailing quiet): the channel's noise shaping and room
    # are FFTs of the whole take, several times slower at lengths with large prime factors.
    n = next_fast_len(int(round(script.duration * WORLD_SR)), real=True)
    audio = synthesize(spk, script, WORLD_SR, n, rng, open_q=spk.open_q, close_q=spk.close_q,  # type: ignore[arg-type]
                       frication_hz=band)
    if motion is not None and motion > 0:
        audio = _turbulence(audio, script.events, motion, np.random.default_rng([seed, index, key, take, MOTION_KEY, 1]))
    if version >= 7 and kind == "sneeze" and motion is not None and motion > 0:
        audio = _release_sweep(audio, script.events, motion,
                               np.random.default_rng([seed, index, key, take, ARTIC_KEY, 1]))
    ch = None
    if channel:
        ch_rng = np.random.default_rng([seed, index, key, take, 0xC4A])
        ch = _at_rate(draw_channel(ch_rng, WORLD_CHANNEL_RANGES), WORLD_SR)
        if capture != NO_CAPTURE and ch != Channel():  # a studio take has no phone capture
            ch = replace(ch, **capture.draw(np.random.default_rng([seed, index, key, take, AGC_KEY]),
                                            np.random.default_rng([seed, index, key, take, NS_KEY]),
                                            np.random.default_rng([seed, index, key, take, OPUS_KEY])))
        if version >= 7 and ch.snr_db is not None:  # the rest of the chain as world 4-6's
            ch = replace(ch, snr_db=_level_snr(np.random.default_rng([seed, index, key, take, ARTIC_KEY, 2])))
        if version >= 11 and ch.rt60_s:  # the room as heard from the SNR's microphone distance
            distance = _levels(np.random.default_rng([seed, index, key, take, ARTIC_KEY, 2]))[2]
            room_rng = np.random.default_rng([seed, index, key, take, ROOM_KEY])
            ch = replace(ch, drr_db=_room_drr(ch.rt60_s, distance, room_rng))
        audio = apply_channel(audio, WORLD_SR, ch, ch_rng)
    info = {"speaker": spk.sid, "action": kind, "take": take, "version": version, "motion": motion,
            "lead_s": lead, "trail_s": trail,
            "duration_s": script.duration, "events": script.events,
            "channel": None if ch is None else ch.to_dict()}
    return resample(audio, WORLD_SR, sr), info


def _vary_vowel(s: Script, rng: np.random.Generator) -> None:
    """The take's vowel quality (``VOWEL_RANGES``), in place."""
    r = VOWEL_RANGES
    sd = float(rng.uniform(*r["drift_sd"]))
    jaw = s.tracks["jaw_open"] * float(rng.uniform(*r["jaw_scale"])) * (1 + _smooth_noise(rng, s.n, 2.0, 2 * sd))
    s.tracks["jaw_open"] = np.clip(jaw, 0.0, 1.0)
    for key in ("lip_corner_pull", "lip_round", "lip_corner_depress", "lip_stretch"):
        offset = float(rng.uniform(*r[key])) + _smooth_noise(rng, s.n, 3.0, sd)
        s.tracks[key] = np.clip(s.tracks[key] + offset, 0.0, 1.0)


def _spectral_motion(s: Script, action: str, spk: Speaker, rng: np.random.Generator, version: int = 5) -> float:
    """World 5's mechanisms of spectral change (the ranges above ``MOTION_KEY``; world 6's laugh
    f0 steps ``LAUGH_CALL_STEP_SD_6``), in place on a world-4 script; every draw from ``rng``, so
    the world-4 take underneath is unchanged. Returns the take's strength k (info ``motion``)."""
    # The take's strength of world 5's mechanisms, k in [-1, 1]: above 0 its action's mechanisms
    # and an articulatory wander at k, below 0 a steadier take than world 4's (``_steadier``), so
    # the world spans world 4's spectral motion on both sides rather than moving to a new rate.
    k = float(rng.uniform(-1.0, 1.0))
    if k < 0:
        _steadier(s, -k)
        if action == "cry":
            _steady_wails(s, spk, rng, -k)
        return k
    rate = float(np.exp(rng.uniform(*np.log(ARTIC_RATE_HZ))))
    sd = k * float(rng.uniform(*ARTIC_SD))
    s.tracks["jaw_open"] = np.clip(s.tracks["jaw_open"] * (1 + _smooth_noise(rng, s.n, rate, 2 * sd)), 0.0, 1.0)
    for key in ("lip_corner_pull", "lip_round", "lip_stretch"):
        s.tracks[key] = np.clip(s.tracks[key] + _smooth_noise(rng, s.n, rate, sd), 0.0, 1.0)
    if action == "laugh":
        _laugh_calls(s, spk, rng, k, LAUGH_CALL_STEP_SD_6 if version >= 6 else LAUGH_CALL_STEP_SD)
    elif action == "sneeze":
        _sneeze_release(s, rng, k)
    return k


def _turbulence(audio: np.ndarray, events: list[tuple[str, float, float]], k: float,
                rng: np.random.Generator) -> np.ndarray:
    """``audio`` (at ``WORLD_SR``) plus non-stationary turbulent noise over its
    ``TURBULENT_SEGMENTS`` (the ranges above them), at strength ``k`` (0-1)."""
    from scipy.signal import butter, sosfilt

    out = audio.astype(float)
    for name, on, off in events:
        if name not in TURBULENT_SEGMENTS:
            continue
        a, b = int(on * WORLD_SR), min(len(out), int(off * WORLD_SR) + int(0.01 * WORLD_SR))
        if b - a < 32:
            continue
        level = float(np.sqrt(np.mean(out[a:b] ** 2)))
        t = np.arange(b - a) / WORLD_SR
        noise = np.zeros(b - a)
        for _ in range(int(rng.integers(TURBULENT_BANDS[0], TURBULENT_BANDS[1] + 1))):
            fc = float(np.exp(rng.uniform(*np.log(TURBULENT_CENTRE_HZ))))
            sos = butter(2, [fc / 1.5, min(fc * 1.5, 0.45 * WORLD_SR)], "bandpass", fs=WORLD_SR, output="sos")
            band = sosfilt(sos, rng.standard_normal(b - a))
            knots = rng.normal(0.0, float(rng.uniform(*TURBULENT_SD_DB)), int(t[-1] * rng.uniform(*TURBULENT_RATE_HZ)) + 2)
            gain_db = np.interp(t, np.linspace(0.0, t[-1], len(knots)), knots)
            noise += band / (band.std() + 1e-12) * 10 ** (gain_db / 20)
        shape = env(t, 0.0, t[-1] - 0.01, 0.002, 0.01)
        noise *= shape * k * float(rng.uniform(0.5, 1.0)) * level / (np.sqrt(np.mean(noise ** 2)) + 1e-12)
        out[a:b] += noise
    return _below_full_scale(out)


def _below_full_scale(out: np.ndarray) -> np.ndarray:
    """``out`` as float32, scaled down to a 0.95 peak if an added noise took it above."""
    peak = np.abs(out).max()
    return (out * (0.95 / peak if peak > 0.95 else 1.0)).astype(np.float32)


def _steadier(s: Script, amount: float) -> None:
    """A steadier voice than world 4's by ``amount`` (0-1): within voicing, f0 and the vowel
    blended towards their ``STEADY_S`` running means (contours, tremor and drift smoothed away)
    and breath noise reduced, as a held, tonal phonation is."""
    width = max(1, int(STEADY_S * CTRL_RATE))
    box = np.ones(width) / width
    v = s.tracks["voicing"]
    voiced = v > 1e-3
    mean_f0 = np.convolve(s.tracks["f0_rel"] * voiced, box, "same") / np.maximum(np.convolve(voiced * 1.0, box, "same"), 1e-9)
    mix = amount * voiced
    s.tracks["f0_rel"] = np.where(voiced, (1 - mix) * s.tracks["f0_rel"] + mix * mean_f0, s.tracks["f0_rel"])
    for key in ("jaw_open", "lip_corner_pull", "lip_round", "lip_stretch"):
        x = s.tracks[key]
        s.tracks[key] = (1 - mix) * x + mix * np.convolve(x, box, "same")
    s.tracks["aspiration"] = s.tracks["aspiration"] * (1 - 0.9 * mix)


def _steady_frication(s: Script, amount: float) -> None:
    """World 9: over each sneeze burst and its tail (until its noise falls below ``STEADY_TAIL_FLOOR`` of
    its peak), the articulators and the aspiration-to-frication ratio blended by ``amount`` (0-1) towards
    their means over it, weighted by the noise's level: a held posture, a stationary noise spectrum."""
    if amount <= 0:
        return
    t = s.t
    noise = s.tracks["frication"] + s.tracks["aspiration"]
    for name, on, off in list(s.events):
        if name != "burst":
            continue
        inside = (t >= on) & (t <= off)
        peak = float(noise[inside].max(initial=0.0))
        if peak <= 0:
            continue
        after = np.flatnonzero((t > off) & (noise < STEADY_TAIL_FLOOR * peak))
        end = t[after[0]] if len(after) else s.duration
        w = np.where((t >= on) & (t <= end), noise, 0.0)
        mix = amount * np.clip(w / (0.05 * peak), 0.0, 1.0)  # fading in with the noise
        share = float((w * s.tracks["aspiration"]).sum() / (w * noise).sum())
        s.tracks["aspiration"] = (1 - mix) * s.tracks["aspiration"] + mix * share * noise
        s.tracks["frication"] = (1 - mix) * s.tracks["frication"] + mix * (1 - share) * noise
        for key in ("jaw_open", "lip_corner_pull", "lip_round", "lip_stretch", "lip_corner_depress"):
            mean = float((w * s.tracks[key]).sum() / w.sum())
            s.tracks[key] = (1 - mix) * s.tracks[key] + mix * mean
        s.events.append(("steady", float(on), float(end)))


def _step(t: np.ndarray, on: float, off: float) -> np.ndarray:
    """1 over [on, off] with 8 ms edges: a call's own value, changing between calls."""
    return env(t, on, off, 0.008, 0.008)


def _laugh_calls(s: Script, spk: Speaker, rng: np.random.Generator, k: float,
                 r: dict[str, tuple[float, float]] = LAUGH_CALL_STEP_SD) -> None:
    t = s.t
    sd_jaw, sd_lip, sd_f0 = (k * float(rng.uniform(*r[key])) for key in ("jaw", "lips", "log_f0"))
    sd_glide, breathy = k * float(rng.uniform(*LAUGH_GLIDE_SD)), k * float(rng.uniform(*LAUGH_BREATHY))
    for name, on, off in s.events:
        if not name.startswith("call:"):
            continue
        w = _step(t, on, off)
        s.tracks["jaw_open"] = np.clip(s.tracks["jaw_open"] + rng.normal(0, sd_jaw) * w, 0.0, 1.0)
        for key in ("lip_corner_pull", "lip_round", "lip_stretch"):
            s.tracks[key] = np.clip(s.tracks[key] + rng.normal(0, sd_lip) * w, 0.0, 1.0)
        voiced = (w > 0.5) & (s.tracks["voicing"] > 1e-3)
        step = float(np.exp(rng.normal(0, sd_f0)))
        glide = 1 + rng.normal(0, sd_glide) * np.clip((t - on) / max(off - on, 1e-6), 0, 1)
        f0 = s.tracks["f0_rel"] * step * np.clip(glide, 0.5, 1.6)
        s.tracks["f0_rel"] = np.where(voiced, np.minimum(f0, _f0_cap(spk)), s.tracks["f0_rel"])
        s.add("aspiration", breathy * w * s.tracks["voicing"])
        level = float(max(s.tracks["voicing"][w > 0.5].max(initial=0.0), s.tracks["aspiration"][w > 0.5].max(initial=0.0)))
        h = float(rng.uniform(*LAUGH_ONSET_S))
        s.add("aspiration", k * rng.uniform(0.4, 1.0) * level * env(t, on, on + h, 0.004, 0.02))
        s.events.append(("onset", float(on), float(on + h)))


def _sneeze_release(s: Script, rng: np.random.Generator, k: float) -> None:
    t = s.t
    for name, on, off in list(s.events):
        if name != "burst":
            continue
        r_len = float(rng.uniform(*SNEEZE_RELEASE_S))
        level = float(max(s.tracks["frication"][(t >= on) & (t <= off)].max(initial=0.0), 0.3))
        release = level * env(t, on, on + 0.3 * r_len, 0.002, 0.7 * r_len)
        s.add("frication", max(k, 0.2) * rng.uniform(0.5, 1.0) * release)  # every sneeze is explosive
        s.add("aspiration", max(k, 0.2) * rng.uniform(0.3, 0.8) * release)
        burst = env(t, on, off, 0.005, 0.03)
        sweep_hz, sweep_sd = float(rng.uniform(*SNEEZE_SWEEP_HZ)), k * float(rng.uniform(*SNEEZE_SWEEP_SD))
        for key in ("jaw_open", "lip_round", "lip_stretch"):
            s.tracks[key] = np.clip(s.tracks[key] + burst * _smooth_noise(rng, s.n, sweep_hz, sweep_sd), 0.0, 1.0)
        turb = 1 + burst * _smooth_noise(rng, s.n, sweep_hz, k * float(rng.uniform(*SNEEZE_TURBULENCE)))
        for key in ("frication", "aspiration"):
            s.tracks[key] = s.tracks[key] * np.clip(turb, 0.1, 2.0)
        s.events.append(("release", float(on), float(on + r_len)))


def max_excursion_st(span_s: float, rise: bool) -> float:
    """World 12: the largest f0 excursion (semitones) a larynx completes within ``span_s`` (Xu & Sun 2002's
    maximum speed ``PITCH_SPEED_RISE``/``PITCH_SPEED_FALL``: d <= (a + b d) T); infinite from T = 1 / b on."""
    a, b = PITCH_SPEED_RISE if rise else PITCH_SPEED_FALL
    return a * span_s / (1 - b * span_s) if b * span_s < 1 else float("inf")


def _pitch_speed_limit(s: Script) -> None:
    """World 12, in place: within each voiced laugh call's voiced span, log f0 scaled about its value at the
    span's start so that its excursion (max - min) is at most ``max_excursion_st`` of the span (rise or fall
    by the sign of end - start); spans already within it are unchanged."""
    voiced = s.tracks["voicing"] > 1e-3
    for name, on, off in s.events:
        if name != "call:voiced":
            continue
        idx = np.flatnonzero(voiced & (s.t >= on) & (s.t < off))
        if len(idx) < 2:
            continue
        semis = 12 * np.log2(s.tracks["f0_rel"][idx])
        d = semis - semis[0]
        excursion = float(d.max() - d.min())
        limit = max_excursion_st((idx[-1] - idx[0]) / CTRL_RATE, bool(d[-1] >= 0))
        if excursion > limit:
            s.tracks["f0_rel"][idx] = 2 ** ((semis[0] + d * (limit / excursion)) / 12)


def _clearer_voicing(s: Script, rng: np.random.Generator) -> None:
    """World 6: the breath noise of the take's voicing times a factor of ``CLEAR_BREATH``
    (log-uniform), fading in with the voicing (unvoiced calls, sobs, gasps, sniffs and breathy
    sighs as they were)."""
    factor = float(np.exp(rng.uniform(*np.log(CLEAR_BREATH))))
    voiced = np.clip(s.tracks["voicing"] / CLEAR_VOICING, 0.0, 1.0)
    s.tracks["aspiration"] = s.tracks["aspiration"] * (1 - (1 - factor) * voiced)


def _steady_wails(s: Script, spk: Speaker, rng: np.random.Generator, steady: float) -> None:
    """``steady``: how steadily this crier holds a wail, from world 4's (0) to all of it (1)."""
    t = s.t
    for name, on, off in s.events:
        if name != "wail":
            continue
        inside = (t >= on) & (t <= off) & (s.tracks["voicing"] > 1e-3)
        if not inside.any():
            continue
        frac = np.clip((t - on) / max(off - on, 1e-6), 0, 1)
        level = float(np.median(s.tracks["f0_rel"][inside]))
        depth = float(rng.uniform(*WAIL_TREMOR)) * (1 - steady)
        f0 = level * (1 + rng.uniform(*WAIL_GLIDE) * np.sin(np.pi * frac)) \
            * (1 + depth * np.sin(2 * np.pi * rng.uniform(4.0, 9.0) * t + rng.uniform(0, 6.3)))
        mix = steady * inside
        s.tracks["f0_rel"] = np.where(inside, (1 - mix) * s.tracks["f0_rel"] + mix * np.minimum(f0, _f0_cap(spk)),
                                      s.tracks["f0_rel"])
        s.tracks["aspiration"] = s.tracks["aspiration"] * (1 - 0.9 * mix)
        s.events.append(("steady", float(on), float(off)))


def _levels(rng: np.random.Generator) -> tuple[float, float, float]:
    """(the voice's level at 1 m in dBA, Lombard included; the SNR in dB at the microphone; the
    microphone's distance in m) of one take, from the voice's level, the microphone's distance and the
    room's noise (``LEVEL_DBA``, ``LOMBARD``, ``MIC_DISTANCE_M``, ``NOISE_DBA``)."""
    noise = float(rng.normal(*NOISE_DBA))
    distance = float(np.exp(rng.uniform(*np.log(MIC_DISTANCE_M))))
    voice = float(rng.normal(*LEVEL_DBA)) + LOMBARD[1] * max(0.0, noise - LOMBARD[0])
    return voice, float(np.clip(voice - 20 * np.log10(distance) - noise, *WORLD7_SNR_DB)), distance


def _room_drr(rt60_s: float, distance_m: float, rng: np.random.Generator) -> float:
    """World 11's direct-to-reverberant ratio (dB) of a room of ``rt60_s`` heard ``distance_m`` from
    the mouth (``ROOM_VOLUME_M3``, ``MOUTH_DIRECTIVITY``, ``WORLD11_DRR_DB``)."""
    volume = float(np.exp(rng.uniform(*np.log(ROOM_VOLUME_M3))))
    r_c = 0.057 * np.sqrt(MOUTH_DIRECTIVITY * volume / rt60_s)
    return float(np.clip(20 * np.log10(r_c / distance_m), *WORLD11_DRR_DB))


def _level_snr(rng: np.random.Generator) -> float:
    """World 7's SNR (dB) of one take (``_levels``)."""
    return _levels(rng)[1]


def _effort_source(spk: Speaker, level_dba: float) -> Speaker:
    """World 8: ``spk``'s jitter, shimmer and breathiness at the vocal effort of a voice
    ``level_dba`` at 1 m (``EFFORT_REF_DBA``, ``EFFORT_HALVING_DB``, ``EFFORT_FACTOR``)."""
    f = float(np.clip(2.0 ** (-(level_dba - EFFORT_REF_DBA) / EFFORT_HALVING_DB), *EFFORT_FACTOR))
    return replace(spk, jitter=spk.jitter * f, shimmer=spk.shimmer * f, breathiness=spk.breathiness * f)


def _critically_damped(x: np.ndarray, transition_s: float, rate: float) -> np.ndarray:
    """``x`` through a critically damped second-order low-pass (two equal poles) whose 10-90 %
    step response takes ``transition_s``, advanced by its mean delay (two time constants) so a
    movement is centred where its target changes."""
    from scipy.signal import lfilter, lfilter_zi

    tau = transition_s / 3.36
    alpha = 1.0 - np.exp(-1.0 / (rate * tau))
    b, a = [alpha], [1.0, alpha - 1.0]
    y = x
    for _ in range(2):
        y = lfilter(b, a, y, zi=lfilter_zi(b, a) * y[0])[0]
    lag = int(round(2 * tau * rate))
    return np.concatenate([y[lag:], np.full(lag, y[-1])]) if lag else y


def _articulation(s: Script, rng: np.random.Generator, strength: float) -> None:
    """World 7's articulators (``TRANSITION_S``, ``HOLD_S``, ``TARGET_SD``), in place: a new
    jaw and lip target at every event edge and within long segments, their deviations' sd times
    ``strength`` (world 5's k where it is positive, 0 in its steadier takes), and every
    articulator track through the critically damped dynamics."""
    transition = float(rng.uniform(*TRANSITION_S))
    edges = sorted({0.0, s.duration} | {min(max(x, 0.0), s.duration) for _, on, off in s.events for x in (on, off)})
    points: list[float] = []
    for a, b in zip(edges[:-1], edges[1:]):
        x = a
        while x < b:
            points.append(x)
            x += float(rng.uniform(*HOLD_S))
    idx = np.clip(np.searchsorted(np.array(points), s.t, side="right") - 1, 0, len(points) - 1)
    for key, sd in TARGET_SD.items():
        targets = rng.normal(0.0, strength * float(rng.uniform(*sd)), len(points))
        s.tracks[key] = np.clip(s.tracks[key] + targets[idx], 0.0, 1.0)
    for key in ("jaw_open", "lip_corner_pull", "lip_round", "lip_stretch", "lip_corner_depress"):
        s.tracks[key] = np.clip(_critically_damped(s.tracks[key], transition, CTRL_RATE), 0.0, 1.0)


def _release_sweep(audio: np.ndarray, events: list[tuple[str, float, float]], k: float,
                   rng: np.random.Generator) -> np.ndarray:
    """``audio`` (at ``WORLD_SR``) plus, over each sneeze burst, frication noise whose centre
    moves from ``SWEEP_FROM_HZ`` down to ``SWEEP_TO_HZ`` with the articulators' dynamics, at
    ``SWEEP_LEVEL`` times world 5's strength ``k`` (0-1)."""
    from scipy.signal import butter, sosfilt

    out = audio.astype(float)
    centres = np.geomspace(700.0, 7000.0, 10)
    transition = float(rng.uniform(*TRANSITION_S))
    for name, on, off in events:
        if name != "burst":
            continue
        a, b = int(on * WORLD_SR), min(len(out), int(off * WORLD_SR) + int(0.05 * WORLD_SR))
        if b - a < 64:
            continue
        level = float(np.sqrt(np.mean(out[a:b] ** 2)))
        t = np.arange(b - a) / WORLD_SR
        start = float(np.log(rng.uniform(*SWEEP_FROM_HZ)))
        step = np.where(t >= float(rng.uniform(0.0, 0.3)) * (off - on), 1.0, 0.0)
        centre = np.exp(start + (float(np.log(rng.uniform(*SWEEP_TO_HZ))) - start)
                        * _critically_damped(step, transition, WORLD_SR))
        noise = np.zeros(b - a)
        for fc in centres:
            sos = butter(2, [fc / 1.26, min(fc * 1.26, 0.45 * WORLD_SR)], "bandpass", fs=WORLD_SR, output="sos")
            band = sosfilt(sos, rng.standard_normal(b - a))
            noise += band / (band.std() + 1e-12) * np.exp(-0.5 * (np.log(fc / centre) / 0.35) ** 2)
        noise *= env(t, 0.0, t[-1] - 0.03, 0.003, 0.03)
        noise *= k * float(rng.uniform(*SWEEP_LEVEL)) * level / (np.sqrt(np.mean(noise ** 2)) + 1e-12)
        out[a:b] += noise
    return _below_full_scale(out)


def _at_rate(ch, sr: int):
    """The channel as a recording made at ``sr``: a converter above it changes nothing, and a
    codec low-pass at or above 0.45 ``sr`` is the converter's own."""
    keep_rate = ch.sample_rate is not None and ch.sample_rate < sr
    codec = ch.codec_lowpass_hz if ch.codec_lowpass_hz is not None and ch.codec_lowpass_hz < 0.45 * sr else None
    return replace(ch, sample_rate=ch.sample_rate if keep_rate else None, codec_lowpass_hz=codec)
