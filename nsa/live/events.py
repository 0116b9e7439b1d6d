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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nsa.errors import InputError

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
    docstring. ``mute_s = 0`` turns both off (the plain detector). ``lookback`` is how many frames
    before its decision an onset can lie (the live preroll must hold them).
    """

    def __init__(self, fps: float = 60.0, on_db: float = 8.0, off_db: float = 4.0,
                 attack_s: float = 0.03, hangover_s: float = 1.0, min_event_s: float = 0.12,
                 max_event_s: float = 12.0, floor_window_s: float = 2.0, floor_percentile: float = 20.0,
                 mute_s: float = 0.0, gate_hold_s: float = GATE_HOLD_S, mute_settle_s: float = MUTE_SETTLE_S):
        if not on_db > off_db >= 0:
            raise InputError(f"expected on_db > off_db >= 0, got on_db={on_db}, off_db={off_db}",
                             field="detect")
        if not (mute_s >= 0 and gate_hold_s >= 0 and mute_settle_s >= 0):
            raise InputError(f"expected mute_s >= 0, gate_hold_s >= 0 and mute_settle_s >= 0, got {mute_s}, "
                             f"{gate_hold_s}, {mute_settle_s}", field="detect")
        self.fps = float(fps)
        self.on_db, self.off_db = float(on_db), float(off_db)
        self.attack = max(1, int(round(attack_s * fps)))
        self.hangover = max(1, int(round(hangover_s * fps)))
        self.min_event = max(1, int(round(min_event_s * fps)))
        self.max_event = int(round(max_event_s * fps))
        self.floor_percentile = float(floor_percentile)
        self._hist = np.zeros(max(8, int(round(floor_window_s * fps))))
        self.mute = 0 if mute_s <= 0 else max(1, int(round(mute_s * fps)))
        self.gate_hold = int(round(gate_hold_s * fps)) if self.mute else 0
        self.settle = int(round(mute_settle_s * fps)) if self.mute else 0
        self.lookback = max(self.attack, self.gate_hold + max(self.mute, self.attack))
        self.reset()

    def reset(self) -> None:
        self.t = 0
        self._n_hist = 0
        self.floor_db: float | None = None
        self.active = False
        self._run = 0
        self._quiet = 0
        self.onset_frame = -1
        self.offset_frame = -1
        self._zeros = 0                    # frames in a row holding digital silence, up to this one
        self._run_min = 0.0                # the least they read
        self._zero_db = 0.0                # the least the last mute read (what a gate hides reads so)
        self._stretch: int | None = None   # first frame with sound after a mute, until the next mute
        self._loud = self._loud_run = 0    # its longest run of frames on_db over the zeros, the current one

    def _note_quiet(self, e: float) -> None:
        h = self._hist
        h[self._n_hist % len(h)] = e
        self._n_hist += 1
        k = min(self._n_hist, len(h))
        self.floor_db = float(np.percentile(h[:k], self.floor_percentile))

    def push(self, log_energy: float, silent: bool = False) -> str | None:
        e = float(log_energy) * _DB
        t = self.t
        self.t += 1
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
        if not self.active:
            # (the first ``settle`` frames after a mute only learn the new floor: three frames of
            # babble or hum are no floor yet)
            if e > self.floor_db + self.on_db and (self._stretch is None or t - self._stretch >= self.settle):
                self._run += 1
                if self._run >= self.attack:
                    self.active, self._quiet = True, 0
                    self.onset_frame = t - self._run + 1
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
        self._quiet = self._quiet + 1 if e < self.floor_db + self.off_db else 0
        if t + 1 - self.onset_frame >= self.max_event:
            self.active, self._run = False, 0
            self.offset_frame = t + 1
            self._n_hist = 0
            self._note_quiet(e)
            return "offset"
        if self._quiet >= self.hangover:
            self.active, self._run = False, 0
            self.offset_frame = t + 1 - self._quiet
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
        self.active, self._run = True, 0
        self._quiet = self.mute
        self.onset_frame, self._stretch = t - self.mute + 1 - length, None
        assert self.floor_db is not None
        self.floor_db = min(self.floor_db, self._run_min)
        return True


def detect_events(log_energy: np.ndarray, detector: EventDetector | None = None,
                  silent: np.ndarray | None = None) -> list[Event]:
    """Batch form: every event in a clip (events shorter than ``min_event_s`` are dropped).
    ``silent``: per frame, digital silence (``nsa.features.digital_silence``); None: none known."""
    det = detector or EventDetector()
    det.reset()
    energy = np.asarray(log_energy, dtype=float)
    marks = np.zeros(len(energy), bool) if silent is None else np.asarray(silent, dtype=bool)
    if marks.shape != energy.shape:
        raise InputError(f"expected one digital-silence mark per frame ({len(energy)}), got {marks.shape}",
                         field="silent")
    events = []
    for e, z in zip(energy, marks):
        if det.push(e, bool(z)) == "offset" and det.offset_frame - det.onset_frame >= det.min_event:
            events.append(Event(det.onset_frame, det.offset_frame))
    if det.active and det.t - det.onset_frame >= det.min_event:
        events.append(Event(det.onset_frame, det.t))
    return events
