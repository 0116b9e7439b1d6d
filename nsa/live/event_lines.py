"""``nsa live --events FILE`` (``-``: stdout): the session's events as they happen, one JSON
object per line, flushed per line, for a program that reacts to them while the head moves (a ROS
node, a show-control system). The ``--json`` document comes only at the end.

Lines (keys in docs/JSON.md, "nsa live --events"):

- ``{"type": "onset", "t_s", "onset_s"}``: an event began;
- ``{"type": "choice", "t_s", "onset_s", "choice"}``: a choice was applied (the live event's
  ``choices`` entry: what is shown from ``applied_at_s``);
- ``{"type": "offset", "t_s", "event"}``: an event ended; ``event`` is the live event as the
  ``--json`` document lists it;
- ``{"type": "end", "t_s", "stop_reason"}``: the session is over (the last line).

``t_s`` is the session time of the frame at which the line was made (s from the run's start).
The lines are made by the pipeline's observer, on the frame loop, and written by a thread of
their own through a bounded queue: a reader that is slow or stops reading never delays a servo
command; lines that find the queue full, or whose write fails (the reader closed the pipe), are
counted (``dropped``) and said in one warning at the end.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from typing import Any, TextIO

from nsa.io.jsonable import finite, json_default

log = logging.getLogger(__name__)

QUEUE_LINES = 4096        # lines waiting for a slow reader before new ones are dropped
CLOSE_WAIT_S = 2.0        # at the end, how long the last lines may take to be written


class EventLines:
    """The observer that turns the pipeline's per-frame view of its current event into lines.

    ``attach(pipeline)`` before the run (the ended events are read from ``pipeline.events``);
    the instance is the ``observer`` callable; ``close(stop_reason)`` after the run (it closes
    ``out`` too when ``owns_out``)."""

    def __init__(self, out: TextIO, fps: float, queue_lines: int = QUEUE_LINES, owns_out: bool = False):
        self.out, self.fps, self.owns_out = out, float(fps), owns_out
        self.written = 0
        self.dropped = 0
        self._events: list[Any] = []
        self._seen_ended = 0          # records of pipeline.events already reported
        self._open: float | None = None   # onset_s of the event whose onset was reported
        self._choices = 0             # its choices reported
        self._t = 0.0
        self._q: queue.Queue[str | None] = queue.Queue(maxsize=queue_lines)
        self._writer = threading.Thread(target=self._write, name="nsa-event-lines", daemon=True)
        self._writer.start()

    def attach(self, pipeline: Any) -> None:
        self._events = pipeline.events

    def __call__(self, t: float, a: Any, target: Any, sent: Any, event: dict[str, Any] | None) -> None:
        self._t = float(t)
        self._report_ended()
        if event is not None:
            if self._open != event["onset_s"]:
                self._open, self._choices = event["onset_s"], 0
                self._put({"type": "onset", "t_s": self._t, "onset_s": event["onset_s"]})
            self._report_choices(event)

    def close(self, stop_reason: str | None) -> None:
        """The events the run ended (a last one closed at the stop), then the end line; waits up to
        ``CLOSE_WAIT_S`` for the writer (a reader that stopped reading is not waited for)."""
        self._report_ended()
        self._put({"type": "end", "t_s": self._t, "stop_reason": stop_reason})
        try:
            self._q.put(None, timeout=CLOSE_WAIT_S)
        except queue.Full:
            pass
        self._writer.join(CLOSE_WAIT_S)
        if self.owns_out and not self._writer.is_alive():
            self.out.close()
        if self.dropped:
            log.warning("--events: %d line(s) not delivered: the reader fell behind or went away", self.dropped)

    def _report_ended(self) -> None:
        while self._seen_ended < len(self._events):
            ev = self._events[self._seen_ended].to_dict(self.fps)
            self._seen_ended += 1
            if self._open != ev["onset_s"]:   # began and ended between two looks
                self._open, self._choices = ev["onset_s"], 0
                self._put({"type": "onset", "t_s": self._t, "onset_s": ev["onset_s"]})
            self._report_choices(ev)
            self._put({"type": "offset", "t_s": self._t, "event": ev})
            self._open, self._choices = None, 0

    def _report_choices(self, ev: dict[str, Any]) -> None:
        for choice in ev["choices"][self._choices:]:
            self._put({"type": "choice", "t_s": self._t, "onset_s": ev["onset_s"], "choice": choice})
        self._choices = len(ev["choices"])

    def _put(self, obj: dict[str, Any]) -> None:
        line = json.dumps(finite(obj), sort_keys=True, default=json_default, allow_nan=False)
        try:
            self._q.put_nowait(line)
        except queue.Full:
            self.dropped += 1

    def _write(self) -> None:
        while True:
            line = self._q.get()
            if line is None:
                return
            try:
                self.out.write(line + "\n")
                self.out.flush()
                self.written += 1
            except (OSError, ValueError):   # the reader went away (EPIPE), or the file was closed
                self.dropped += 1
