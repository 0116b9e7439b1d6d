"""The live pipeline: audio source -> streaming MFCC -> event detection -> bank selection ->
fixed-lag synthesis -> retarget -> safety gate -> backend, one command per motion frame.

A core module: it never imports robot, sim or sounddevice. The caller (nsa/cli.py, tests,
benchmarks) builds the backend, wraps it in a ``robot.safety.SafetyGate`` and passes the gate
in; this module only calls ``gate.send``, ``gate.tick`` and reads ``gate.fault``/``gate.stats``,
and enters the gate as a context manager so every exit (end of input, ``--duration``, Ctrl-C,
a lost audio device, a backend fault) leaves the head in the rig's safe state.

Per frame: the detector decides onset/offset; at the onset the action and the bank model are
chosen on the event's first frames (``nsa.detect.choose_model``), then revised while the event
is young; a changed model restarts the synthesiser on the event so far and cross-fades to it.
Between events the face holds neutral with optional idle motion (breathing, blinks). Every
change of source (idle -> event, model switch, event -> idle) is a cross-fade from the pose last
sent, so the motion has no jumps; the gate's velocity/acceleration caps are a second guard.
"""

from __future__ import annotations

import json
import logging
import time
import tomllib
from concurrent.futures import Future, ThreadPoolExecutor
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from nsa.detect import ActionClassifier, Choice, EventDetector, choose_model
from nsa.errors import InputError
from nsa.features import StreamingMfcc, frame_start
from nsa.io.atomic import write_text
from nsa.io.jsonable import json_default
from nsa.live.sources import Source, SourceLostError
from nsa.live.timing import CycleTimer, StageTimes
from nsa.paths import CONFIG_DIR

log = logging.getLogger(__name__)

# A paced source that delivers nothing for this long is treated as lost (a stalled driver, an
# unplugged USB microphone that PortAudio still reports active).
SOURCE_STALL_S = 1.0

LIVE_CONFIG = CONFIG_DIR / "live.toml"
STAGES = ("features", "detect", "select", "select_wait", "synth", "retarget", "gate", "frame", "arrival_to_command")
MAX_EVENTS_KEPT = 10000


@dataclass(frozen=True)
class LiveConfig:
    """config/live.toml; see the comments there."""
    blocksize: int = 256
    ring_seconds: float = 2.0
    lag: int = 8
    method: str = "avhmm+"
    detect: dict[str, float] = field(default_factory=dict)
    first_s: float = 0.15
    revise_s: float = 0.25
    settle_s: float = 1.0
    bank_weight: float = 0.0
    min_confidence: float = 0.35
    blend_in_s: float = 0.12
    blend_out_s: float = 0.35
    blend_switch_s: float = 0.2
    idle: bool = True
    breath_period_s: float = 4.0
    breath: dict[str, float] = field(default_factory=dict)
    blink_every_s: tuple[float, float] = (2.5, 6.0)
    blink_s: float = 0.5
    blink: dict[str, float] = field(default_factory=dict)
    seed: int = 0

    @classmethod
    def load(cls, path: str | Path | None = None, **overrides: Any) -> LiveConfig:
        path = Path(path or LIVE_CONFIG)
        try:
            d = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise InputError("live config not found", path=path) from None
        except tomllib.TOMLDecodeError as e:
            raise InputError(f"not valid TOML ({e})", path=path) from e
        a, s, sel, b, i = (d.get(k, {}) for k in ("audio", "synth", "select", "blend", "idle"))
        try:
            cfg = cls(blocksize=int(a.get("blocksize", 256)), ring_seconds=float(a.get("ring_seconds", 2.0)),
                      lag=int(s.get("lag", 8)), method=str(s.get("method", "avhmm+")),
                      detect=dict(d.get("detect", {})),
                      first_s=float(sel.get("first_s", 0.15)), revise_s=float(sel.get("revise_s", 0.25)),
                      settle_s=float(sel.get("settle_s", 1.0)),
                      bank_weight=float(sel.get("bank_weight", 0.0)),
                      min_confidence=float(sel.get("min_confidence", 0.35)),
                      blend_in_s=float(b.get("in_s", 0.12)), blend_out_s=float(b.get("out_s", 0.35)),
                      blend_switch_s=float(b.get("switch_s", 0.2)), idle=bool(i.get("enabled", True)),
                      breath_period_s=float(i.get("breath_period_s", 4.0)),
                      breath={k: float(v) for k, v in i.get("breath", {}).items()},
                      blink_every_s=tuple(float(v) for v in i.get("blink_every_s", (2.5, 6.0))),  # type: ignore[arg-type]
                      blink_s=float(i.get("blink_s", 0.5)),
                      blink={k: float(v) for k, v in i.get("blink", {}).items()},
                      seed=int(i.get("seed", 0)))
        except (TypeError, ValueError) as e:
            raise InputError(f"bad value ({e})", path=path) from e
        cfg = cls(**{**cfg.__dict__, **overrides})
        if cfg.lag < 0:
            raise InputError(f"expected lag >= 0 frames, got {cfg.lag}", path=path, field="synth.lag")
        if cfg.method not in ("avhmm", "avhmm+"):
            raise InputError(f"expected 'avhmm' or 'avhmm+', got {cfg.method!r}", path=path,
                             field="synth.method")
        try:
            EventDetector(**cfg.detect)
        except TypeError as e:
            raise InputError(f"unknown detector option ({e})", path=path, field="detect") from e
        return cfg

    def synth_options(self) -> Any:
        """avhmm+ (the measured better method) when the lag covers its look-ahead, else the paper's."""
        from nsa.hmm.synth import PAPER, plus_options

        if self.method == "avhmm":
            return PAPER
        plus = plus_options()
        if self.lag < plus.context + plus.smooth:
            log.warning("lag %d frames is shorter than avhmm+'s look-ahead (%d frames): using the "
                        "paper's avhmm", self.lag, plus.context + plus.smooth)
            return PAPER
        return plus


class FrameClock:
    """Simulated time that advances one motion frame per ``advance()``: give it to the gate
    (and the backend) when audio is fed faster than real time, so rate caps act per frame."""

    def __init__(self, fps: float):
        self.dt = 1.0 / fps
        self.t = 0.0

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float | None = None) -> None:
        self.t += self.dt if dt is None else dt


class IdleMotion:
    """Neutral pose plus a slow breathing sway and random blinks, per frame (deterministic)."""

    def __init__(self, names: tuple[str, ...], neutral: np.ndarray, cfg: LiveConfig, fps: float):
        self.fps = fps
        self.neutral = np.asarray(neutral, dtype=float)
        self.enabled = cfg.idle
        idx = {n: i for i, n in enumerate(names)}
        self._breath = np.zeros(len(names))
        for n, amp in cfg.breath.items():
            if n in idx:
                self._breath[idx[n]] = amp
        self._blink = self.neutral.copy()
        self._blink_mask = np.zeros(len(names), dtype=bool)
        for n, v in cfg.blink.items():
            if n in idx:
                self._blink[idx[n]] = v
                self._blink_mask[idx[n]] = True
        self._period = cfg.breath_period_s
        self._blink_len = max(1, int(round(cfg.blink_s * fps)))
        self._every = cfg.blink_every_s
        self._rng = np.random.default_rng(cfg.seed)
        self._next_blink = self._draw(0)
        self._out = self.neutral.copy()

    def _draw(self, t: int) -> int:
        return t + int(self._rng.uniform(*self._every) * self.fps)

    def pose(self, t: int) -> np.ndarray:
        if not self.enabled:
            return self.neutral
        phase = 2 * np.pi * t / (self._period * self.fps)
        np.multiply(self._breath, 0.5 * (1 - np.cos(phase)), out=self._out)
        self._out += self.neutral
        k = t - self._next_blink
        if 0 <= k < self._blink_len:
            w = np.sin(np.pi * (k + 0.5) / self._blink_len)  # close and reopen
            self._out[self._blink_mask] += w * (self._blink - self.neutral)[self._blink_mask]
        elif k >= self._blink_len:
            self._next_blink = self._draw(t)
        return self._out


class Blend:
    """Cross-fade from a frozen pose to a moving target over n frames (smoothstep weights)."""

    def __init__(self, n_servos: int):
        self._from = np.zeros(n_servos)
        self._k = 0
        self._n = 0
        self._out = np.zeros(n_servos)

    def start(self, from_pose: np.ndarray, n_frames: int) -> None:
        self._from[:] = from_pose
        self._k, self._n = 0, max(1, int(n_frames))

    def apply(self, target: np.ndarray) -> np.ndarray:
        if self._k >= self._n:
            self._out[:] = target
            return self._out
        self._k += 1
        x = self._k / self._n
        w = x * x * (3 - 2 * x)
        np.multiply(self._from, 1 - w, out=self._out)
        self._out += w * target
        return self._out


@dataclass
class EventRecord:
    onset_frame: int
    offset_frame: int | None = None
    action: str | None = None
    model: str | None = None
    confidence: float = 0.0
    revisions: int = 0
    choices: list[dict[str, Any]] = field(default_factory=list)

    def to_dict(self, fps: float) -> dict[str, Any]:
        return {"onset_s": self.onset_frame / fps,
                "offset_s": None if self.offset_frame is None else self.offset_frame / fps,
                "action": self.action, "model": self.model, "confidence": self.confidence,
                "revisions": self.revisions, "choices": self.choices}


@dataclass
class LiveResult:
    stop_reason: str
    frames: int
    seconds: float
    events: list[dict[str, Any]]
    stats: dict[str, Any]
    recording: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {"stop_reason": self.stop_reason, "frames": self.frames, "seconds": self.seconds,
                "events": self.events, "stats": self.stats, "recording": self.recording}


class _BackendFault(Exception):
    pass


class LivePipeline:
    """One live session's state. ``run(source)`` drives the gate until the source ends, the
    duration elapses, Ctrl-C, a lost device or a backend fault; it returns a ``LiveResult``.

    ``retarget`` maps one frame of markers ``(30, 3)`` to servo angles in ``retarget.servo_names``
    order; ``gate`` is a SafetyGate-like object over the same servos. ``frame_clock`` (optional)
    is advanced once per frame: pass the same ``FrameClock`` to the gate when the source is
    read faster than real time.
    """

    def __init__(self, bank: Any, retarget: Any, gate: Any, *, classifier: ActionClassifier | None = None,
                 config: LiveConfig | None = None, frame_clock: FrameClock | None = None,
                 clock: Callable[[], float] = time.perf_counter):
        self.bank = bank
        self.retarget = retarget
        self.gate = gate
        self.classifier = classifier
        self.cfg = config or LiveConfig.load()
        self._options = self.cfg.synth_options()
        self.fps = float(bank.fps)
        self.names: tuple[str, ...] = tuple(retarget.servo_names)
        missing = sorted(set(self.names) - set(gate.servo_names))
        if missing:
            raise InputError(f"the retarget drives servos the backend lacks: {', '.join(missing)}",
                             field="retarget")
        self.frame_clock = frame_clock
        self.clock = clock
        self.neutral = np.asarray(retarget.neutral_q_, dtype=float)
        self.idle = IdleMotion(self.names, self.neutral, self.cfg, self.fps)
        self.blend = Blend(len(self.names))
        self.detector = EventDetector(fps=self.fps, **self.cfg.detect)
        self.mfcc = StreamingMfcc(bank.sr, bank.fps, bank.features)
        self.times = StageTimes(STAGES)
        self._synths: dict[str, Any] = {}
        d = self.mfcc.dim
        self._event_buf = np.zeros((self.detector.max_event + self.detector.attack + 1, d))
        self._preroll = np.zeros((self.detector.attack + 1, d))
        self._first = max(3, int(round(self.cfg.first_s * self.fps)))
        self._revise = max(1, int(round(self.cfg.revise_s * self.fps)))
        self._settle = int(round(self.cfg.settle_s * self.fps))
        self.events: list[EventRecord] = []
        self.t = 0
        self._reset_event()
        self._last_out = self.neutral.copy()
        self._recording: dict[str, list] | None = None
        self._executor: ThreadPoolExecutor | None = None

    # -- selection and synthesis --------------------------------------------------------------
    def synth_for(self, model: str) -> Any:
        """The model's fixed-lag synthesiser, built once per session (its set-up is the costly part)."""
        if model not in self._synths:
            from nsa.hmm.synth import FixedLagSynthesizer

            self._synths[model] = FixedLagSynthesizer(self.bank.model(model), self.bank.preprocessor,
                                                      lag=self.cfg.lag, options=self._options)
        return self._synths[model]

    def warm_up(self) -> None:
        """Build every model's synthesiser and run one selection before the stream starts, so
        the first onset pays no set-up cost."""
        for name in self.bank.names:
            self.synth_for(name)
        choose_model(self.bank, np.zeros((self._first, self.mfcc.dim)), self.classifier, self.cfg.bank_weight)

    def _reset_event(self) -> None:
        self._ev: EventRecord | None = None
        self._ev_len = 0
        self._synth: Any = None
        self._synth_target: np.ndarray | None = None
        self._last_choice_len = 0
        # A selection running on the worker thread, and how many event frames it was given.
        self._pending: tuple[Future, int] | None = None

    def _animates(self, choice: Choice) -> bool:
        return choice.model is not None and choice.confidence >= self.cfg.min_confidence \
            and choice.action != "other"

    def _select_job(self, A: np.ndarray, current: str | None) -> tuple[Choice, Any, np.ndarray | None, float]:
        """Worker side: choose, and if the model changes, run its synthesiser over the event so
        far (the costly part: scoring every model and catching up). Touches only the synthesiser
        of a model other than ``current``, which the frame loop is not using."""
        t0 = time.perf_counter()
        choice = choose_model(self.bank, A, self.classifier, self.cfg.bank_weight)
        synth, out = None, None
        if self._animates(choice) and choice.model != current:
            synth = self.synth_for(choice.model)
            synth.reset()
            for a in A:
                m = synth.push(a)
                out = m if m is not None else out
        return choice, synth, out, time.perf_counter() - t0

    def _submit_choice(self) -> None:
        assert self._ev is not None
        self._last_choice_len = self._ev_len
        A = self._event_buf[:self._ev_len].copy()
        if self._executor is None:
            fut: Future = Future()
            fut.set_result(self._select_job(A, self._ev.model))
        else:
            fut = self._executor.submit(self._select_job, A, self._ev.model)
        self._pending = (fut, len(A))

    def _apply_choice(self, fut: Future, n_done: int) -> None:
        ev = self._ev
        assert ev is not None
        choice, synth, out, seconds = fut.result()
        self.times.record("select", seconds)
        ev.choices.append({"at_s": (ev.onset_frame + n_done) / self.fps,
                           "applied_at_s": (ev.onset_frame + self._ev_len) / self.fps, **choice.to_dict()})
        new_model = choice.model if self._animates(choice) else None
        if ev.model is not None and new_model != ev.model:
            ev.revisions += 1
        ev.action, ev.confidence = choice.action, choice.confidence
        if new_model == ev.model:
            return
        prev = ev.model
        ev.model = new_model
        self._synth, self._synth_target = synth, None
        if synth is not None:
            # Frames that arrived while the worker ran (a few) are fed here; the current frame
            # (the last one buffered) is pushed by the caller as usual.
            for a in self._event_buf[n_done:self._ev_len - 1]:
                m = synth.push(a)
                out = m if m is not None else out
            if out is not None:
                self._synth_target = self.retarget.markers_to_servos(out)
        n = self.cfg.blend_in_s if prev is None else self.cfg.blend_switch_s
        self.blend.start(self._last_out, int(round(n * self.fps)))

    # -- one motion frame ------------------------------------------------------------------------
    def process_frame(self, a: np.ndarray, arrival: float) -> dict[str, float]:
        """Advance the state by one frame of MFCCs ``a`` and send one command; returns it."""
        c = self.clock
        t0 = c()
        det = self.detector
        ev_change = det.push(a[0])
        pre = self._preroll
        pre[:-1] = pre[1:]
        pre[-1] = a
        if ev_change == "onset":
            n = min(det.t - det.onset_frame, len(pre))
            self._reset_event()
            self._ev = EventRecord(det.onset_frame)
            self._event_buf[:n] = pre[-n:]
            self._ev_len = n
        elif self._ev is not None and self._ev_len < len(self._event_buf):
            self._event_buf[self._ev_len] = a
            self._ev_len += 1
        t1 = c()
        self.times.record("detect", t1 - t0)

        if self._ev is not None and ev_change != "offset":
            if self._pending is not None and self._pending[0].done():
                (fut, n_done), self._pending = self._pending, None
                self._apply_choice(fut, n_done)
            elif self._pending is None:
                first = self._last_choice_len == 0
                due = self._ev_len >= self._first if first else \
                    self._ev_len <= self._settle and self._ev_len - self._last_choice_len >= self._revise
                if due:
                    self._submit_choice()
            t2 = c()
            self.times.record("select_wait", t2 - t1)
            t1 = t2
            if self._synth is not None:
                m = self._synth.push(a)
                t2 = c()
                self.times.record("synth", t2 - t1)
                if m is not None:
                    self._synth_target = self.retarget.markers_to_servos(m)
                    t3 = c()
                    self.times.record("retarget", t3 - t2)
                    t2 = t3
                t1 = t2
        if ev_change == "offset" and self._ev is not None:
            # A selection still running for this event is dropped (its result is never applied).
            self._ev.offset_frame = det.offset_frame
            if len(self.events) < MAX_EVENTS_KEPT:
                self.events.append(self._ev)
            was_animated = self._ev.model is not None
            self._reset_event()
            if was_animated:
                self.blend.start(self._last_out, int(round(self.cfg.blend_out_s * self.fps)))

        if self._synth is not None and self._synth_target is not None:
            target = self._synth_target
        elif self._synth is not None:
            target = self._last_out     # the synthesiser's lag has not produced a frame yet
        else:
            target = self.idle.pose(self.t)
        out = self.blend.apply(target)
        self._last_out[:] = out
        sent = self.gate.send(dict(zip(self.names, out.tolist())))
        self.gate.tick()
        t4 = c()
        self.times.record("gate", t4 - t1)
        self.times.record("frame", t4 - t0)
        if arrival == arrival:  # not NaN
            self.times.record("arrival_to_command", t4 - arrival)
        if self.frame_clock is not None:
            self.frame_clock.advance()
        if self._recording is not None:
            self._recording["servos"].append([self.t / self.fps] + [sent.get(n, np.nan) for n in self.names])
        self.t += 1
        if getattr(self.gate, "fault", None) is not None:
            raise _BackendFault(self.gate.fault.message)
        return sent

    # -- the session ------------------------------------------------------------------------------
    def run(self, source: Source, *, duration_s: float | None = None, paced: bool = False,
            record: str | Path | None = None, stats_path: str | Path | None = None,
            progress: Callable[[str], None] | None = None) -> LiveResult:
        """Run until the source ends (or ``duration_s`` of audio, Ctrl-C, a lost device, a fault).

        ``paced=True`` runs the loop on a ``CycleTimer`` at the frame rate (a microphone or a
        real-time file); otherwise frames are processed as fast as the source yields them.
        """
        if source.sample_rate != self.bank.sr:
            raise InputError(f"source rate {source.sample_rate} Hz differs from the bank's {self.bank.sr} Hz",
                             field="sample_rate")
        if record is not None:
            self._recording = {"audio": [], "servos": []}
        hop = int(round(self.bank.sr / self.fps))
        buf = np.zeros(max(4 * hop, source.ring.capacity // 2), dtype=np.float32)
        # Paced, the loop polls the ring at half the audio block period, not once per motion
        # frame: a frame is processed as soon as its last block has arrived, so waiting for the
        # next tick adds at most ~2.7 ms (a frame-rate tick added up to 16.7 ms).
        poll_s = min(1.0 / self.fps, source.blocksize / source.sample_rate) / 2
        timer = CycleTimer(poll_s) if paced else None
        # Paced, selection runs on a worker thread so a frame never waits for it; unpaced (audio
        # faster than real time) it runs in line, so results land at the same stream frame on
        # every run.
        if paced:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="nsa-select")
        max_frames = None if duration_s is None else int(round(duration_s * self.fps))
        reason = "end of input"
        t_start = time.perf_counter()
        ring = source.ring
        # Per-frame linear algebra is on 13-D vectors: BLAS threads only add hand-off latency
        # (measured 2.7x slower per clip with OpenBLAS's default threads on 2 shared cores).
        source.start()  # a missing microphone fails here, before any servo is powered
        try:
            with threadpool_limits(limits=1, user_api="blas"), self.gate:
                if timer:
                    timer.start()
                last_audio = time.monotonic()
                try:
                    while True:
                        if max_frames is not None and self.t >= max_frames:
                            reason = "duration"
                            break
                        source.check()
                        t0 = self.clock()
                        # Unpaced, read one hop at a time so each frame's audio has just arrived.
                        n = source.read_into(buf if paced else buf[:hop])
                        frames = self.mfcc.push(buf[:n])
                        if self._recording is not None and n:
                            self._recording["audio"].append(buf[:n].copy())
                        t1 = self.clock()
                        if len(frames):
                            self.times.record("features", (t1 - t0) / len(frames))
                        done0 = self.mfcc.frames_out - len(frames)
                        for k, a in enumerate(frames):
                            last_sample = int(frame_start(done0 + k + 1, self.bank.sr, self.fps)) - 1
                            self.process_frame(a, ring.arrival_time(last_sample))
                            if max_frames is not None and self.t >= max_frames:
                                break
                        if n:
                            last_audio = time.monotonic()
                        elif paced:
                            # No audio this pass: the gate's watchdog still runs, so a stream that
                            # stalls without erroring eases the head to neutral, not a held pose;
                            # a stall past SOURCE_STALL_S is a lost device (safe stop).
                            self.gate.tick()
                            if time.monotonic() - last_audio > SOURCE_STALL_S:
                                raise SourceLostError(f"no audio for {SOURCE_STALL_S:g} s "
                                                      "(the input stream stalled)")
                        if source.finished:
                            break
                        if timer:
                            timer.wait()
                except KeyboardInterrupt:
                    reason = "interrupted"
                    log.warning("interrupted: stopping safely")
                except SourceLostError as e:
                    reason = f"source lost: {e}"
                    log.error("%s: stopping safely", e)
                except _BackendFault as e:
                    reason = f"backend fault: {e}"
                    log.error("backend fault (%s): stopping safely", e)
                finally:
                    if self._ev is not None and len(self.events) < MAX_EVENTS_KEPT:
                        self.events.append(self._ev)
                        self._reset_event()
        finally:
            source.stop()
            if self._executor is not None:
                self._executor.shutdown(wait=True, cancel_futures=True)
                self._executor = None
        seconds = time.perf_counter() - t_start
        stats = self.stats(source, timer)
        rec_path = None
        if record is not None:
            rec_path = str(self.save_recording(record, stats))
        result = LiveResult(reason, self.t, seconds, [e.to_dict(self.fps) for e in self.events], stats, rec_path)
        if stats_path is not None:
            write_text(stats_path, json.dumps(result.to_json(), indent=2, default=json_default))
        if progress:
            progress(f"stopped ({reason}) after {self.t} frames, {len(self.events)} events")
        return result

    def stats(self, source: Source | None = None, timer: CycleTimer | None = None) -> dict[str, Any]:
        out: dict[str, Any] = {"latency": self.times.to_dict(), "lag_frames": self.cfg.lag,
                               "lag_ms": self.cfg.lag * 1e3 / self.fps, "fps": self.fps}
        if timer is not None:
            out["timer"] = timer.stats()
        if source is not None:
            out["ring"] = source.ring.stats()
        gstats = getattr(self.gate, "stats", None)
        if gstats is not None:
            out["gate"] = gstats.as_dict() if hasattr(gstats, "as_dict") else gstats
        fault = getattr(self.gate, "fault", None)
        out["fault"] = None if fault is None else fault.__dict__
        return out

    def recorded_servos(self) -> np.ndarray:
        """The commands sent so far (T, n) rad in ``names`` order (needs ``run(record=...)``)."""
        rows = (self._recording or {}).get("servos", [])
        return np.asarray(rows, dtype=float).reshape(-1, len(self.names) + 1)[:, 1:]

    def save_recording(self, folder: str | Path, stats: Mapping[str, Any]) -> Path:
        """audio.wav, servos.csv (time_s + servo names, radians as sent) and session.json."""
        from nsa.io.audio import save_audio

        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        rec = self._recording or {"audio": [], "servos": []}
        audio = np.concatenate(rec["audio"]) if rec["audio"] else np.zeros(0, np.float32)
        save_audio(folder / "audio.wav", audio, self.bank.sr)
        write_servo_csv(folder / "servos.csv", self.names, np.asarray(rec["servos"]).reshape(-1, len(self.names) + 1))
        write_text(folder / "session.json", json.dumps({"events": [e.to_dict(self.fps) for e in self.events],
                                                        "stats": stats}, indent=2, default=json_default))
        return folder


def write_servo_csv(path: str | Path, names: tuple[str, ...], rows: np.ndarray) -> Path:
    """A servo trajectory CSV: ``time_s`` then one column per servo (radians), atomically."""
    lines = [",".join(("time_s",) + tuple(names))]
    lines += [",".join(f"{v:.6f}" for v in r) for r in np.asarray(rows, dtype=float)]
    write_text(path, "\n".join(lines) + "\n")
    return Path(path)


def bank_neutral_face(bank: Any) -> np.ndarray:
    """The bank's neutral face (30, 3) mm: the per-marker median of its training frames, in the
    space its synthesised markers live in; re-aims a retarget at the bank's output."""
    from nsa.retarget import estimate_neutral

    V = np.concatenate([bank.model(n).train_visual_ for n in bank.names])
    return estimate_neutral(bank.preprocessor.inverse(V))


