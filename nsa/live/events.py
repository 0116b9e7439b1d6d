"""Event detection in a continuous stream: when a non-speech sound starts and ends.

The paper says a non-speech sound "must first be detected" and stops there. ``EventDetector``
compares per-frame log energy with a tracked noise floor, with hysteresis (a higher threshold to
start an event than to keep it) and a hangover (an event ends only after ``hangover_s`` below the
lower threshold), so the bursts of one laugh make one event.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nsa.errors import InputError

_DB = 10.0 / np.log(10.0)        # natural-log energy -> dB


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
    """

    def __init__(self, fps: float = 60.0, on_db: float = 8.0, off_db: float = 4.0,
                 attack_s: float = 0.03, hangover_s: float = 1.0, min_event_s: float = 0.12,
                 max_event_s: float = 12.0, floor_window_s: float = 2.0, floor_percentile: float = 20.0):
        if not on_db > off_db >= 0:
            raise InputError(f"expected on_db > off_db >= 0, got on_db={on_db}, off_db={off_db}",
                             field="detect")
        self.fps = float(fps)
        self.on_db, self.off_db = float(on_db), float(off_db)
        self.attack = max(1, int(round(attack_s * fps)))
        self.hangover = max(1, int(round(hangover_s * fps)))
        self.min_event = max(1, int(round(min_event_s * fps)))
        self.max_event = int(round(max_event_s * fps))
        self.floor_percentile = float(floor_percentile)
        self._hist = np.zeros(max(8, int(round(floor_window_s * fps))))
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

    def _note_quiet(self, e: float) -> None:
        h = self._hist
        h[self._n_hist % len(h)] = e
        self._n_hist += 1
        k = min(self._n_hist, len(h))
        self.floor_db = float(np.percentile(h[:k], self.floor_percentile))

    def push(self, log_energy: float) -> str | None:
        e = float(log_energy) * _DB
        t = self.t
        self.t += 1
        if self.floor_db is None:
            self._note_quiet(e)
        assert self.floor_db is not None
        if not self.active:
            if e > self.floor_db + self.on_db:
                self._run += 1
                if self._run >= self.attack:
                    self.active, self._quiet = True, 0
                    self.onset_frame = t - self._run + 1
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


def detect_events(log_energy: np.ndarray, detector: EventDetector | None = None) -> list[Event]:
    """Batch form: every event in a clip (events shorter than ``min_event_s`` are dropped)."""
    det = detector or EventDetector()
    det.reset()
    events = []
    for e in np.asarray(log_energy, dtype=float):
        if det.push(e) == "offset" and det.offset_frame - det.onset_frame >= det.min_event:
            events.append(Event(det.onset_frame, det.offset_frame))
    if det.active and det.t - det.onset_frame >= det.min_event:
        events.append(Event(det.onset_frame, det.t))
    return events
