"""``--view``: watch a live or replayed session in rerun (https://rerun.io), or record it to an
``.rrd`` file when there is no display.

What is streamed, on the ``session_time`` timeline (seconds of audio since the start):

- ``audio/level_db``: the frame energy (dB, the MFCC's c0 as the detector sees it);
- ``events``: a text line when an event starts and when its action and model are chosen
  (``action confidence -> model``), and ``events/active`` (1 inside an event);
- ``servos/target``, ``servos/sent``, ``servos/measured``: one series per servo (rad) for what
  the pipeline asked, what the safety gate wrote and what the backend reports;
- ``rig``: the rig rendered at the measured pose (a few times a second, on a worker thread so the
  loop never waits for it), when the caller hands in a renderer.

rerun is an optional dependency (``pip install 'nsa[view]'``); without it ``--view`` fails in one
line naming the install. This module imports neither ``sim`` nor MuJoCo: nsa/cli.py passes the
renderer in (``sim.render.PoseRenderer``), and a Dynamixel session gets none.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nsa.errors import NsaError

TIMELINE = "session_time"
INSTALL_HINT = "pip install 'nsa[view]' (rerun-sdk)"
DB_PER_NEPER = 10 / np.log(10)


class ViewError(NsaError):
    """The view cannot start: rerun missing, or no viewer and no file to write."""


def _rerun() -> Any:
    try:
        import rerun
    except ImportError:
        raise ViewError(f"--view needs rerun: {INSTALL_HINT}") from None
    return rerun


class SessionView:
    """One rerun recording of a session. ``target``: ``"viewer"`` spawns the rerun viewer (a
    display is needed); a path ending in ``.rrd`` records to that file. Use as a context manager."""

    def __init__(self, target: str | Path, servo_names: Sequence[str], *,
                 renderer: Callable[[], Callable[[np.ndarray], np.ndarray]] | None = None,
                 render_hz: float = 5.0, application: str = "nsa"):
        rr = _rerun()
        self.rr = rr
        self.names = tuple(servo_names)
        self.rec = rr.RecordingStream(application)
        target = str(target)
        if target.endswith(".rrd"):
            Path(target).parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(target)
            self.path: Path | None = Path(target)
        elif target == "viewer":
            try:
                self.rec.spawn()
            except Exception as e:  # no display, no viewer binary: say how to record instead
                raise ViewError(f"cannot start the rerun viewer ({e}); record to a file with --view FILE.rrd") from e
            self.path = None
        else:
            raise ViewError(f"--view {target}: expected a file name ending in .rrd (or no value for the viewer)")
        for kind in ("target", "sent", "measured"):
            self.rec.log(f"servos/{kind}", rr.SeriesLines(names=list(self.names)), static=True)
        self.rec.log("audio/level_db", rr.SeriesLines(names=["frame energy (dB)"]), static=True)
        self._event_key: tuple[Any, ...] | None = None
        self._render_every = 0.0 if render_hz <= 0 else 1.0 / render_hz
        self._last_render = -np.inf
        self._poses: queue.Queue[tuple[float, np.ndarray] | None] = queue.Queue(maxsize=1)
        self._worker: threading.Thread | None = None
        self._worker_error: BaseException | None = None
        if renderer is not None and self._render_every:
            self._worker = threading.Thread(target=self._render_loop, args=(renderer,), name="nsa-view-render",
                                            daemon=True)
            self._worker.start()

    # -- what the session reports -------------------------------------------------------------
    def audio_levels(self, times_s: np.ndarray, energy: np.ndarray) -> None:
        """A whole clip's frame energies (MFCC c0, nepers) at once (replay knows them upfront)."""
        rr = self.rr
        self.rec.send_columns("audio/level_db", indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(times_s))],
                              columns=rr.Scalars.columns(scalars=np.asarray(energy, float) * DB_PER_NEPER))

    def frame(self, t_s: float, target: np.ndarray, sent: np.ndarray, measured: np.ndarray | None = None, *,
              energy: float | None = None, event: Mapping[str, Any] | None = None) -> None:
        """One motion frame at ``t_s``: servo angles (rad, ``servo_names`` order), the frame's energy
        (MFCC c0) and the current event record (``action``, ``confidence``, ``model``) or None."""
        rr, rec = self.rr, self.rec
        rec.set_time(TIMELINE, duration=float(t_s))
        rec.log("servos/target", rr.Scalars(np.asarray(target, float)))
        rec.log("servos/sent", rr.Scalars(np.asarray(sent, float)))
        if measured is not None:
            rec.log("servos/measured", rr.Scalars(np.asarray(measured, float)))
        if energy is not None:
            rec.log("audio/level_db", rr.Scalars(float(energy) * DB_PER_NEPER))
        self.event_state(event)
        if self._worker is not None and measured is not None and t_s - self._last_render >= self._render_every:
            self._last_render = t_s
            try:
                self._poses.put_nowait((float(t_s), np.array(measured, float)))
            except queue.Full:  # the renderer is behind: skip this pose, never wait
                pass

    def event_state(self, event: Mapping[str, Any] | None) -> None:
        """Log a line whenever the current event starts, ends or changes action/model."""
        key = None if event is None else (event.get("onset_s"), event.get("action"), event.get("model"))
        if key == self._event_key:
            return
        rr, rec = self.rr, self.rec
        if event is None:
            rec.log("events", rr.TextLog("event ended", level="INFO"))
        elif event.get("action") is None:
            rec.log("events", rr.TextLog(f"event at {float(event['onset_s']):.2f} s", level="INFO"))
        else:
            conf = event.get("confidence")
            rec.log("events", rr.TextLog(f"{event['action']} {0.0 if conf is None else float(conf):.2f} -> "
                                         f"{event.get('model') or 'not animated'}", level="INFO"))
        rec.log("events/active", rr.Scalars(0.0 if event is None else 1.0))
        self._event_key = key

    # -- the rendered rig ------------------------------------------------------------------------
    def _render_loop(self, factory: Callable[[], Callable[[np.ndarray], np.ndarray]]) -> None:
        render = None
        try:
            render = factory()  # GL contexts belong to the thread that made them
            while (item := self._poses.get()) is not None:
                t_s, q = item
                image = render(q)
                self.rec.set_time(TIMELINE, duration=t_s)
                self.rec.log("rig", self.rr.Image(image).compress(jpeg_quality=85))
        except BaseException as e:  # reported by close(); the session itself goes on
            self._worker_error = e
        finally:
            close = getattr(render, "close", None)
            if close is not None:
                close()

    def close(self) -> None:
        if self._worker is not None:
            while True:
                try:
                    self._poses.put(None, timeout=0.1)
                    break
                except queue.Full:
                    if not self._worker.is_alive():
                        break
            self._worker.join(timeout=30)
            self._worker = None
        self.rec.flush()
        self.rec.disconnect()
        if self._worker_error is not None:
            raise ViewError(f"the view's rig renderer failed: {self._worker_error}") from self._worker_error

    def __enter__(self) -> "SessionView":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ViewedGate:
    """A gate that shows every frame it sends in a ``SessionView`` (target, sent, measured),
    timed at ``rate_hz`` sends per second of session; everything else is the wrapped gate's."""

    def __init__(self, gate: Any, view: SessionView, rate_hz: float,
                 measure: Callable[[], np.ndarray | None] | None = None,
                 event: Callable[[], Mapping[str, Any] | None] | None = None):
        self._gate, self._view, self._dt = gate, view, 1.0 / rate_hz
        self._measure, self._event = measure, event
        self.sends = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self._gate, name)

    @property
    def servo_names(self) -> tuple[str, ...]:
        return tuple(self._gate.servo_names)

    @property
    def mode(self) -> str:
        return str(self._gate.mode)

    @property
    def fault(self) -> Any:
        return self._gate.fault

    @property
    def stats(self) -> Any:
        return self._gate.stats

    def send(self, targets: Mapping[str, float]) -> dict[str, float]:
        return dict(self._gate.send(targets))

    def tick(self) -> dict[str, float]:
        return dict(self._gate.tick())

    def send_array(self, q: np.ndarray) -> np.ndarray:
        sent = np.asarray(self._gate.send_array(q))
        measured = None if self._measure is None else self._measure()
        self._view.frame(self.sends * self._dt, q, sent, measured,
                         event=None if self._event is None else self._event())
        self.sends += 1
        return sent

    def __enter__(self) -> "ViewedGate":
        self._gate.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        self._gate.__exit__(*exc)


def measure_from(backend: Any, names: Sequence[str]) -> Callable[[], np.ndarray | None]:
    """The backend's reported joint angles (rad, ``names`` order), or None before it connects."""
    def measure() -> np.ndarray | None:
        try:
            state = backend.read_state(names)
        except Exception:  # not connected yet, or a read the gate will handle: nothing to show
            return None
        return np.array([state[n].position for n in names], dtype=float)
    return measure
