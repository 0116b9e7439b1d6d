"""Event detection in a continuous stream: when a non-speech sound starts and ends.

The paper says a non-speech sound "must first be detected" and stops there. ``EventDetector``
compares per-frame log energy with a tracked noise floor, with hysteresis (a higher threshold to
start an event than to keep it) and a hangover (an event ends only after ``hangover_s`` below the
lower threshold), so the bursts of one laugh make one event.

Digital silence (issue 9 item 6): the front end's floor is pinned at ``min_floor_dbfs`` (-70 dBFS)
while a run of exact zeros lies in its window, so a noise floor above that level reads tens of dB
right after the zeros, and the detector's own floor (read on the zeros) is 0. A *mute* (``mute_s``
of frames in a row holding digital silence: a stream's start, an app's mute, a gate closed; a 20 ms
dropout marks at most 3 frames at 60 fps and never is one) therefore restarts the floor at the
first frame with sound, as at a stream's start: what follows starts an event only by rising
``on_db`` over its own floor. A noise-gated voice is its own floor too, so a second cue: a stretch
after a mute that falls back into a mute within ``gate_hold_s`` is a gate at work (a floor does
not stop), and is one event from its first frame, decided when the mute is confirmed. Without
digital silence every decision is the plain detector's. Opt-in (``mute_s = 0``, off, by default):
it starts some gated voices late (docs/results/real_voices.md, "Session 27: L").

A room's noise (issue 9, "a noise-only clip animates nothing"; real_voices.md "Session 28: L" and
"Session 29: L"): the features' column 0 is the level over the front end's floor, the minimum of the
last 4 s, which one deep dip of babble drops by 10-20 dB for 4 s: the column steps up and the plain
detector starts an event that lasts until ``max_event_s``. And 50 Hz hum seen through one-hop frames
at 60 fps swings 5-15 dB in a 6-frame cycle. The band level itself (re full scale, never below the
front end's ``min_floor_dbfs``: what the column reads where that floor is at its pin) has no floor
to step, and as a power mean over 0.1 s (whole periods of 50 Hz, 60 Hz and their harmonics) hum reads
flat: ``LevelReader`` detects on it (session 28's opt-in detector; the first frames of a stream,
before one whole window, only learn the floor, and a stream whose first window lies ``on_db`` over
the floor its first ``floor_window_s`` show began inside a sound).

With ``level_s`` > 0 the detector's decisions and frames are the plain detector's, and the band
level only confirms them: an event is announced once the band level says sound on one of its
frames (a ``LevelReader`` on it is inside an event, or its 0.1 s level lies ``on_db`` over the
reader's floor), and one the level never confirms (a floor-drop step, a hum peak) is never
announced. Its frames are those up to its end's decision, the hangover included: a sound the
level shows there, before the end is decided, confirms the event too. Why not the reader's own
onsets: on takes in babble, the plain detector's event often starts on a floor drop 0.1-0.4 s
before the voice and the voice comes inside it (a yawn's quiet opening 1-3 s later), where the
level reader starts late or loses it; confirming
keeps every onset the plain detector had, and costs a later decision only where the level rises
later than the column (a loud onset is confirmed on the plain detector's own frame). A gate cue's
event (digital silence on both sides) needs no confirmation. The preroll (``lookback``) then holds
an event's frames from its onset to a confirmation up to ``max_event_s`` later.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nsa.errors import InputError
from nsa.features import MfccConfig, StreamingMfcc, digital_silence, mfcc

_DB = 10.0 / np.log(10.0)        # natural-log energy -> dB
# A mute: this long of frames in a row holding digital silence (4 frames at 60 fps). A zero run marks
# every frame its window overlaps by ZERO_RUN_S, so a 20 ms dropout (packet loss, a USB underrun)
# marks at most 3 one-hop frames and never restarts the floor; a gate closed or an app muted does.
MUTE_S = 0.06
# The gate cue: a stretch after a mute that is back in a mute within this is a sound a gate let
# through. Chosen on a design set (takes 17-20 of P01-P08 through the default channel model, noise
# seeds 100-102; never a measured rule's set): with 0.5 s, 7 of its 128 takes started more than 0.3 s
# later than with the plain detector, with 0.8 s one (docs/results/real_voices.md, "Session 27: L").
GATE_HOLD_S = 0.8
# The first frames after a mute only learn the new floor: a restarted floor of three frames is their
# minimum, and babble or 50 Hz hum seen at 60 fps swings 10-15 dB within 0.2 s (same design set:
# 0.2 and 0.3 s tie, 0.5 s loses two gated laughs).
MUTE_SETTLE_S = 0.2
# ``level_s``: the band level's power-mean window. 0.1 s holds whole periods of 50 and 60 Hz and of
# their harmonics, and a whole number of 60 fps frames, so a steady hum reads one value (first
# principles, not tuned on any set: at 30 fps it is 3 frames, the 50 Hz cycle's length there too).
LEVEL_S = 0.1
# ``floor_dip_s``: how long of its history the level reader's floor has at or under it. A full floor
# window has its floor_percentile (20 % of 2 s: 0.4 s) there; a young one (the stream's first seconds,
# or after a restart) only 20 % of the few frames it holds, so a dip of babble 0.05-0.1 s long (all
# talkers quiet at once) became the floor and the babble's return read on_db over it. 0.15 s: the
# least that starts no event on 910 design noise clips, where 8-talker babble then comes no nearer
# confirming on a young floor (1.5 dB under) than on a full one; more starts more voices later
# (docs/results/real_voices.md, "Session 31: L"; opt-in, 0: off).
FLOOR_DIP_S = 0.15


@dataclass(frozen=True)
class Event:
    onset: int           # first frame of the event
    offset: int          # first frame after it


class EventDetector:
    """Streaming onset/offset detection on per-frame log energy (MFCC column 0, natural log).

    ``push(e)`` returns ``"onset"`` or ``"offset"`` on the frame the decision is made, else None;
    ``onset_frame``/``offset_frame`` then give the frame the event really started/ended (the
    decision comes ``attack`` frames after the onset and ``hangover`` frames after the offset).
    The noise floor is a low percentile of the last ``floor_window_s`` of quiet frames (minimum
    statistics: a lone digital-silence frame cannot drag it down, a burst cannot lift it); it
    is frozen during an event. An event longer than ``max_event_s`` is a change of background,
    not an event: it is closed and the floor restarts from the current level.

    ``push(e, silent)``: ``silent`` says the frame holds digital silence (``nsa.features.
    digital_silence`` / ``StreamingMfcc.silent``); mutes and the gate cue are in the module
    docstring. ``mute_s = 0`` turns both off (the plain detector). ``level_s`` > 0: the band level
    confirms the events (module docstring; ``push`` then needs ``level``). ``lookback`` is how many
    frames before its decision an onset can lie (the live preroll must hold them).
    """

    def __init__(self, fps: float = 60.0, on_db: float = 8.0, off_db: float = 4.0,
                 attack_s: float = 0.03, hangover_s: float = 1.0, min_event_s: float = 0.12,
                 max_event_s: float = 12.0, floor_window_s: float = 2.0, floor_percentile: float = 20.0,
                 mute_s: float = 0.0, gate_hold_s: float = GATE_HOLD_S, mute_settle_s: float = MUTE_SETTLE_S,
                 level_s: float = 0.0, floor_dip_s: float = 0.0):
        if not on_db > off_db >= 0:
            raise InputError(f"expected on_db > off_db >= 0, got on_db={on_db}, off_db={off_db}",
                             field="detect")
        if not (mute_s >= 0 and gate_hold_s >= 0 and mute_settle_s >= 0):
            raise InputError(f"expected mute_s >= 0, gate_hold_s >= 0 and mute_settle_s >= 0, got {mute_s}, "
                             f"{gate_hold_s}, {mute_settle_s}", field="detect")
        if not (np.isfinite(level_s) and 0 <= level_s <= 1.0):
            raise InputError(f"expected 0 <= level_s <= 1 s, got {level_s!r}", field="detect.level_s")
        if not (np.isfinite(floor_dip_s) and 0 <= floor_dip_s <= floor_window_s):
            raise InputError(f"expected 0 <= floor_dip_s <= floor_window_s ({floor_window_s} s), got {floor_dip_s!r}",
                             field="detect.floor_dip_s")
        # push() is fed the band level too (``band_level``/``StreamingLevel``): it confirms the events
        self.reads_level = level_s > 0
        self.smooth = 1  # frames in the level's power mean (the frame alone: the plain detector)
        self.fps = float(fps)
        self.on_db, self.off_db = float(on_db), float(off_db)
        self.attack = max(1, int(round(attack_s * fps)))
        self.hangover = max(1, int(round(hangover_s * fps)))
        self.min_event = max(1, int(round(min_event_s * fps)))
        self.max_event = int(round(max_event_s * fps))
        self.floor_percentile = float(floor_percentile)
        self._hist = np.zeros(max(8, int(round(floor_window_s * fps))))
        self.dip = 0  # frames of history the floor must have at or under it (the level reader's floor_dip_s)
        self.mute = 0 if mute_s <= 0 else max(1, int(round(mute_s * fps)))
        self.gate_hold = int(round(gate_hold_s * fps)) if self.mute else 0
        self.settle = int(round(mute_settle_s * fps)) if self.mute else 0
        self.start_window = 0
        self.lookback = max(self.attack, self.gate_hold + max(self.mute, self.attack))
        self.reader: LevelReader | None = None
        if self.reads_level:
            self.reader = LevelReader(level_s, fps=fps, on_db=on_db, off_db=off_db, attack_s=attack_s,
                                      hangover_s=hangover_s, min_event_s=min_event_s, max_event_s=max_event_s,
                                      floor_window_s=floor_window_s, floor_percentile=floor_percentile,
                                      mute_s=mute_s, gate_hold_s=gate_hold_s, mute_settle_s=mute_settle_s,
                                      floor_dip_s=floor_dip_s)
            # an event is confirmed up to its whole length after its onset: the preroll holds it
            self.lookback = max(self.lookback, self.max_event)
        self.reset()

    def reset(self) -> None:
        self.t = 0
        self.last_db = -np.inf             # the newest frame's level as read (smoothed), dB
        self._n_hist = 0
        self.floor_db: float | None = None
        self.active = False
        self._run = 0
        self._quiet = 0
        self._quiet_from = 0               # the frame the current quiet run began, read unsmoothed
        self.onset_frame = -1
        self.offset_frame = -1
        self._zeros = 0                    # frames in a row holding digital silence, up to this one
        self._run_min = 0.0                # the least they read
        self._zero_db = 0.0                # the least the last mute read (what a gate hides reads so)
        self._stretch: int | None = None   # first frame with sound after a mute, until the next mute
        self._loud = self._loud_run = 0    # its longest run of frames on_db over the zeros, the current one
        self._raw = np.zeros(self.smooth + self.attack)  # the last frames' unsmoothed dB, newest last
        # the stream's first floor window of (smoothed) levels, until it ends or an event starts
        self._start: list[tuple[float, float]] | None = [] if self.start_window else None
        self._cued = False                 # this frame's onset is the gate cue's
        self._heard = -1                   # the last frame the band level said sound (``reader``)
        self._confirmed = False            # the current event was announced
        reader = getattr(self, "reader", None)   # (set after the first reset, in __init__)
        if reader is not None:
            reader.reset()

    @property
    def in_event(self) -> bool:
        """Inside an announced event (with ``level_s``: the plain detector's event, confirmed)."""
        return self.active and (self.reader is None or self._confirmed)

    def _smoothed(self, e: float) -> float:
        """The power mean of the last ``smooth`` frames, this one included, in dB."""
        if self.smooth == 1:
            return e
        r = self._raw
        r[:-1] = r[1:]
        r[-1] = e
        last = r[-min(self.t, self.smooth):]
        top = float(np.max(last))       # powers re the loudest frame: 10 ** (dB / 10) stays finite
        return top + 10.0 * float(np.log10(np.mean(10.0 ** ((last - top) / 10.0))))

    def _raw_onset(self, c: int) -> int | None:
        """The onset of a smoothed run that started at frame ``c``, read on the unsmoothed level:
        the stretch up to the newest frame that stayed over the floor by ``off_db`` (not before the
        window that lifted the mean), from its first frame over it by ``on_db``; None while that
        stretch is shorter than the attack or has no such frame (a lone click lifts the mean for a
        window, but is over before the attack ends)."""
        if self.smooth == 1:
            return c
        assert self.floor_db is not None
        t = self.t - 1                                     # the newest frame, last in ``_raw``
        r = self._raw

        def at(k: int) -> float:
            return float(r[len(r) - 1 - (t - k)])

        lo = max(c - self.smooth + 1, 0, t - len(r) + 1)
        j = t + 1
        while j - 1 >= lo and at(j - 1) > self.floor_db + self.off_db:
            j -= 1
        if t + 1 - j < self.attack:
            return None
        return next((k for k in range(j, t + 1) if at(k) > self.floor_db + self.on_db), None)

    def _started_inside_a_sound(self, t: int, e: float) -> bool:
        """A stream that starts inside a sound (a clip cut from a laugh) has no quiet before it:
        its first whole window is the floor, and what follows rises over it only after a gap. So
        while the floor's first window lasts and no event has started, the stream's first level
        is compared with the floor the frames since have shown: ``on_db`` over it, the stream began
        in a sound, and the event starts at frame 0 (still sounding, or quiet since, as the levels
        since say). Stationary noise and babble read one level: their first window never lies
        ``on_db`` over their floor."""
        assert self._start is not None and self.floor_db is not None
        if t >= self.smooth - 1:                       # (smoothed, unsmoothed) from the first whole window
            self._start.append((e, float(self._raw[-1])))
        start, self._start = self._start, (None if t + 1 >= self.start_window else self._start)
        if not (start and start[0][0] > self.floor_db + self.on_db):
            return False
        quiet = 0
        for v, _ in reversed(start):
            if v >= self.floor_db + self.off_db:
                break
            quiet += 1
        # where the sound fell, read unsmoothed within the window that held the mean up
        first = len(start) - quiet
        ended = max(first - self.smooth + 1, 0)
        for i in range(first - 1, ended - 1, -1):
            if start[i][1] > self.floor_db + self.off_db:
                ended = i + 1
                break
        self.active, self._run, self._start = True, 0, None
        self.onset_frame, self._quiet = 0, quiet
        self._quiet_from = ended + self.smooth - 1
        return True

    def _raw_offset(self, q: int) -> int:
        """The end of a sound whose smoothed level fell under the floor + ``off_db`` at frame
        ``q`` (the newest): the frame after its last unsmoothed frame over that, within the window
        that held the mean up (never before the onset)."""
        if self.smooth == 1:
            return q
        assert self.floor_db is not None
        low = max(q - self.smooth + 1, self.onset_frame + 1, q - len(self._raw) + 1)
        for j in range(q - 1, low - 1, -1):
            if self._raw[len(self._raw) - 1 - (q - j)] > self.floor_db + self.off_db:
                return j + 1
        return low

    def _note_quiet(self, e: float) -> None:
        h = self._hist
        h[self._n_hist % len(h)] = e
        self._n_hist += 1
        k = min(self._n_hist, len(h))
        q = self.floor_percentile
        if self.dip > 1:  # at least ``dip`` frames at or under the floor (all k of them while k <= dip)
            q = max(q, 100.0 * min(1.0, (self.dip - 1) / max(k - 1, 1)))
        self.floor_db = float(np.percentile(h[:k], q))

    def push(self, log_energy: float, silent: bool = False, level: float | None = None) -> str | None:
        """One frame: ``log_energy`` (column 0), ``silent`` (digital silence), ``level`` (the band
        level, ``band_level``/``StreamingLevel``: needed with ``level_s``). Returns "onset"/"offset"
        on the frame an event is announced/ends."""
        if self.reader is None:
            return self._step(log_energy, silent)
        if level is None:
            raise InputError("this detector (level_s > 0) also reads the band level: pass level= "
                             "(nsa.live.events.band_level / StreamingLevel)", field="level")
        if self.reader.hears(level, silent):
            self._heard = self.t
        change = self._step(log_energy, silent)
        if change == "onset":
            self._confirmed = self._cued or self._heard >= self.onset_frame
            return "onset" if self._confirmed else None
        if change == "offset":
            announced, self._confirmed = self._confirmed, False
            return "offset" if announced else None   # (an event never confirmed is no event)
        if self.active and not self._confirmed and self._heard >= self.onset_frame:
            self._confirmed = True  # the level rose inside the event: announced now, from its onset
            return "onset"
        return None

    def _step(self, log_energy: float, silent: bool) -> str | None:
        """The detector's own decision on one frame (the plain detector's, or the level reader's)."""
        t = self.t
        self.t += 1
        self._cued = False
        e = self._smoothed(float(log_energy) * _DB)
        self.last_db = e
        if t < self.smooth - 1:   # no whole window yet: a prefix of a hum cycle is no level
            self._n_hist, self.floor_db = 0, None
        if self.mute and not self.active:
            if silent:
                self._zeros += 1
                self._run_min = e if self._zeros == 1 else min(self._run_min, e)
                self._loud_run = 0
                if self._zeros == self.mute and self._stretch is not None:
                    if self._gate_closed(t):
                        return "onset"
                    self._stretch = None
            elif self._zeros:
                if self._zeros >= self.mute:  # the floor read on the zeros says nothing: start again
                    self._n_hist, self.floor_db, self._run = 0, None, 0
                    self._stretch, self._loud, self._zero_db = t, 0, self._run_min
                self._zeros = 0
            if self._stretch is not None and not silent:
                self._loud_run = self._loud_run + 1 if e > self._zero_db + self.on_db else 0
                self._loud = max(self._loud, self._loud_run)
        elif self.mute:
            self._zeros = self._zeros + 1 if silent else 0
        if self.floor_db is None:
            self._note_quiet(e)
        assert self.floor_db is not None
        if silent:  # digital silence is no room's quiet: it says nothing of how the stream began
            self._start = None
        if self._start is not None and not self.active and self._started_inside_a_sound(t, e):
            return "onset"
        if not self.active:
            # (the first ``settle`` frames after a mute only learn the new floor: three frames of
            # babble or hum are no floor yet)
            if e > self.floor_db + self.on_db and (self._stretch is None or t - self._stretch >= self.settle):
                self._run += 1
                onset = self._raw_onset(t - self._run + 1) if self._run >= self.attack and t >= self.smooth - 1 else None
                if onset is not None:
                    self.active, self._quiet, self._start = True, 0, None
                    self.onset_frame = onset
                    if self._stretch is not None and self._loud >= self.attack and \
                            self.onset_frame - self._stretch <= self.gate_hold:
                        # a stretch loud over the zeros that rises soon after: one sound from its start
                        self.onset_frame = self._stretch
                    self._stretch = None
                    return "onset"
                return None
            self._run = 0
            self._note_quiet(e)
            return None
        if e < self.floor_db + self.off_db:
            if not self._quiet:  # the quiet run's first frame, read where the unsmoothed level fell
                self._quiet_from = self._raw_offset(t)
            self._quiet += 1
        else:
            self._quiet = 0
        if t + 1 - self.onset_frame >= self.max_event:
            self.active, self._run = False, 0
            self.offset_frame = t + 1
            self._n_hist = 0
            self._note_quiet(e)
            return "offset"
        if self._quiet >= self.hangover:
            self.active, self._run = False, 0
            self.offset_frame = self._quiet_from
            return "offset"
        return None

    def _gate_closed(self, t: int) -> bool:
        """A mute is confirmed at frame ``t`` after the stretch since the last one: if that stretch
        was short (a gate opened and closed on a sound), it becomes an event from its first frame,
        read against the zeros (as a voice through a gate reads against the floor it hides)."""
        assert self._stretch is not None
        length = t - self.mute + 1 - self._stretch  # frames of the stretch, short gaps included
        # (and loud over the zeros, as the plain detector needs it: int16 babble at -90 dBFS makes
        # its own mutes, but reads at the zeros' level)
        if not (self.attack <= length <= self.gate_hold and self._loud >= self.attack):
            return False
        self.active, self._run, self._cued = True, 0, True
        self._quiet, self._quiet_from = self.mute, t + 1 - self.mute
        self.onset_frame, self._stretch = t - self.mute + 1 - length, None
        assert self.floor_db is not None
        self.floor_db = min(self.floor_db, self._run_min)
        return True



class LevelReader(EventDetector):
    """Detection on the band level (session 28's level reader; module docstring): the level as a
    power mean over ``level_s``; onsets, offsets and the attack read on the unsmoothed level;
    the first whole window only learns; a stream that starts inside a sound is an event from
    frame 0. What a detector with ``level_s`` confirms its events with (``EventDetector.reader``);
    on its own it starts many clips that begin inside a sound later than the plain detector."""

    def __init__(self, level_s: float = LEVEL_S, floor_dip_s: float = 0.0, **settings: float):
        super().__init__(floor_dip_s=floor_dip_s, **settings)  # (checks floor_dip_s)
        if not (np.isfinite(level_s) and 0 < level_s <= 1.0):
            raise InputError(f"expected 0 < level_s <= 1 s, got {level_s!r}", field="detect.level_s")
        self.smooth = max(1, int(round(level_s * self.fps)))
        self.dip = int(round(floor_dip_s * self.fps))
        # a stream that starts inside a sound: learnt within the floor's first window
        self.start_window = len(self._hist) if self.smooth > 1 else 0
        # (a smoothed onset lies up to smooth - 1 frames before its run: the raw level's first frame)
        self.lookback = max(self.attack + self.smooth - 1, self.gate_hold + max(self.mute, self.attack),
                            self.start_window)
        self.reset()

    def push(self, log_energy: float, silent: bool = False, level: float | None = None) -> str | None:
        """One frame of band level ``log_energy`` (natural log; ``level`` is not read)."""
        return self._step(log_energy, silent)

    def hears(self, log_energy: float, silent: bool = False) -> bool:
        """Push one frame; True if it is sound: inside an event, or its (smoothed) level already
        lies ``on_db`` over the floor (what starts an event a frame or two later: the attack is
        the plain detector's to check, on the frames it confirms)."""
        self._step(log_energy, silent)
        return self.active or (self.t >= self.smooth and self.floor_db is not None
                               and self.last_db > self.floor_db + self.on_db)

def _level_config(config: MfccConfig) -> MfccConfig:
    # the same front end with an absolute energy column: the band level, no floor taken off (its
    # frames, window and band are the features', so its frames are theirs one for one)
    return MfccConfig.resolve(config, energy="absolute")


def band_level(samples: np.ndarray, sr: int, fps: float, n_frames: int, config: MfccConfig) -> np.ndarray:
    """What a detector with ``level_s`` > 0 reads, per frame: the band level (natural log,
    re full scale) of the front end ``config``'s frames, never below its ``min_floor_dbfs``
    (as its column reads wherever its floor is at that pin). Batch form of ``StreamingLevel``."""
    level = mfcc(samples, sr, fps, n_frames, config=_level_config(config), raw=True)[:, 0]
    return np.maximum(level, config.min_floor_dbfs / _DB)


class StreamingLevel:
    """``band_level`` block by block, in step with a ``StreamingMfcc`` of the same front end:
    ``push(block)`` returns the levels of the frames that push completed."""

    def __init__(self, sr: int, fps: float, config: MfccConfig):
        self._m = StreamingMfcc(sr, fps, _level_config(config), normalise=False)
        self._pin = config.min_floor_dbfs / _DB

    def push(self, block: np.ndarray) -> np.ndarray:
        return np.maximum(self._m.push(block)[:, 0], self._pin)

    def flush(self) -> np.ndarray:
        return np.maximum(self._m.flush()[:, 0], self._pin)


def detect_events(log_energy: np.ndarray, detector: EventDetector | None = None,
                  silent: np.ndarray | None = None, level: np.ndarray | None = None) -> list[Event]:
    """Batch form: every event in a clip (events shorter than ``min_event_s`` are dropped).
    ``silent``: per frame, digital silence (``nsa.features.digital_silence``); None: none known.
    ``level``: per frame, the band level (``band_level``), which a detector with ``level_s`` needs."""
    det = detector or EventDetector()
    det.reset()
    energy = np.asarray(log_energy, dtype=float)
    marks = np.zeros(len(energy), bool) if silent is None else np.asarray(silent, dtype=bool)
    if marks.shape != energy.shape:
        raise InputError(f"expected one digital-silence mark per frame ({len(energy)}), got {marks.shape}",
                         field="silent")
    levels: list[float | None] = [None] * len(energy) if level is None else [float(v) for v in level]
    if len(levels) != len(energy):
        raise InputError(f"expected one band level per frame ({len(energy)}), got {len(levels)}", field="level")
    events = []
    for e, z, lv in zip(energy, marks, levels):
        if det.push(e, bool(z), lv) == "offset" and det.offset_frame - det.onset_frame >= det.min_event:
            events.append(Event(det.onset_frame, det.offset_frame))
    if det.in_event and det.t - det.onset_frame >= det.min_event:
        events.append(Event(det.onset_frame, det.t))
    return events


def clip_events(samples: np.ndarray, sr: int, fps: float, features: np.ndarray, config: MfccConfig,
                detector: EventDetector | None = None) -> list[Event]:
    """Every event in a clip as ``nsa replay`` finds it: ``features`` (the clip's frames from the
    front end ``config``: column 0), plus what the detector's settings read besides, computed from
    ``samples`` at ``sr``: the digital-silence marks (``mute_s``) and the band level (``level_s``)."""
    det = detector or EventDetector(fps=fps)
    n = len(features)
    silent = digital_silence(samples, sr, fps, n, config) if det.mute else None
    level = band_level(samples, sr, fps, n, config) if det.reads_level else None
    return detect_events(np.asarray(features)[:, 0], det, silent, level)
