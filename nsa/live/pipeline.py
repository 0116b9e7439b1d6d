"""The live pipeline: audio source -> streaming MFCC -> event detection -> bank selection ->
fixed-lag synthesis -> retarget -> safety gate -> backend, one command per motion frame.

It never imports robot, sim or sounddevice: the caller (nsa/cli.py, tests, benchmarks) builds the
gate, the retarget and the bank and passes them in (``nsa.live.ports`` says what each must do).
The gate is entered as a context manager, so every exit (end of input, ``--duration``, Ctrl-C,
a lost audio device, a backend fault) leaves the head in the rig's safe state.

Per frame: the detector decides onset/offset; at the onset the action and the bank model are
chosen on the event's first frames (``nsa.live.choose.choose_model``): a provisional choice on
the first ``provisional_s`` starts the onset gesture (``nsa.live.gesture``) until the fixed-lag
synthesiser has produced its first frame, the choice at ``first_s`` is the one the synthesis
was tuned on, and it is revised while the event is young; a changed model restarts the
synthesiser on the event so far and cross-fades to it. Between events the face holds neutral with optional idle motion (breathing, blinks).
Every change of source (idle -> gesture -> event, model switch, event -> idle) is a cross-fade
from the pose last sent, so the motion has no jumps; the gate's velocity/acceleration caps are a
second guard.

In real time (``paced``) the frames go to an output on a deadline clock, interpolated, so a slow
frame or selection never delays a command: given a ``ProcessGate`` (the Dynamixel bus), to the
output process that owns the bus (``nsa.live.output_process``); else, with ``[output] rate_hz``
> 0, to a ``MotionOutput`` thread in front of the gate. Faster than real time the frame loop
sends one command per frame itself (reproducible frame for frame).
"""

from __future__ import annotations

import dataclasses
import gc
import json
import logging
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from nsa.arkit import arkit_name
from nsa.classify import ActionClassifier
from nsa.errors import InputError
from nsa.features import StreamingMfcc, frame_start
from nsa.hmm.synth import OOD_FALLBACK_FRACTION, FixedLagSynthesizer, far_fraction
from nsa.io.atomic import write_text
from nsa.io.jsonable import finite, json_default
from nsa.live.choose import Choice, choose_model
from nsa.live.config import LiveConfig
from nsa.live.drive import send_frame
from nsa.live.events import EventDetector, StreamingLevel
from nsa.live.gesture import OnsetGesture
from nsa.live.motion import Blend, CapFollower, IdleMotion
from nsa.live.output import REST_FRAME, MotionOutput, OutputStopped, background_priority
from nsa.live.output_process import OutputProcess, ProcessGate
from nsa.live.ports import Gate, ModelBank, Retargeter
from nsa.live.records import EventRecord, LiveResult, Recording
from nsa.live.sources import Source, SourceLostError
from nsa.live.stream import ChannelFrames, ChannelIdle, WeightSink
from nsa.live.timing import CycleTimer, FrameClock, StageTimes
from nsa.markers import ACTIONS
from nsa.motion.plan import Caps
from nsa.prep.tracks import TracksPreprocessor
from nsa.retarget import estimate_neutral
from nsa.speech_gate import PrefixGate

log = logging.getLogger(__name__)

# A paced source that delivers nothing for this long is treated as lost (a stalled driver, an
# unplugged USB microphone that PortAudio still reports active).
SOURCE_STALL_S = 1.0
# ... but a device just opened may take a few seconds to deliver its first block (a sound
# server waking an idle sink: PulseAudio's null sink renders 2 s blocks when idle; a Bluetooth
# headset switching to its microphone profile), so the first block gets this long.
FIRST_AUDIO_S = 5.0

STAGES = ("features", "detect", "select", "select_wait", "synth", "retarget", "gate", "frame", "arrival_to_command")
MAX_EVENTS_KEPT = 10000

# What the selection worker returns: the choice, the new model's synthesiser caught up on the
# event (None: no change of model or of how it renders), its last output, the event's fraction of
# frames outside the chosen model's audio and how it is rendered (both None: not animated), and
# the seconds it took, and the onset prefix (s) the speech prefix gate took for talking (None: not).
_Selected = tuple[Choice, FixedLagSynthesizer | None, np.ndarray | None, float | None, str | None, float,
                  float | None]
# How an animated event is rendered (``EventRecord.synthesis``), as replay names it.
SYNTHESIS, FALLBACK = "avhmm+", "fallback:state_means"


class _BackendFault(Exception):
    pass


def check_servos(retarget: Retargeter, gate: Gate) -> tuple[str, ...]:
    """The servo order both sides share; a retarget for other servos (another rig) is an error."""
    names, have = tuple(retarget.servo_names), tuple(gate.servo_names)
    if names != have:
        raise InputError(f"the retarget drives servos ({', '.join(names)}) other than the backend's "
                         f"({', '.join(have)}): fit it for this rig (nsa retarget fit --rig ...)",
                         field="retarget")
    return names


class LivePipeline:
    """One live session's state. ``run(source)`` drives the gate until the source ends, the
    duration elapses, Ctrl-C, a lost device or a backend fault; it returns a ``LiveResult``.

    ``retarget`` and ``gate`` drive the same servos in the same order. ``frame_clock`` (optional)
    is advanced once per frame: pass the same ``FrameClock`` to the gate when the source is read
    faster than real time. ``speech_prefix_gate`` (``nsa.speech_gate.PrefixGate``; the CLI passes
    one when config/live.toml ``[select] speech_prefix_gate`` asks): an event whose onset prefix
    it takes for a person talking is ``other`` from that prefix on, so the face fades to idle
    before the whole-event gate (the classifier's) could decide.
    """

    def __init__(self, bank: ModelBank, retarget: Retargeter, gate: Gate, *,
                 classifier: ActionClassifier | None = None, config: LiveConfig | None = None,
                 frame_clock: FrameClock | None = None, clock: Callable[[], float] = time.perf_counter,
                 observer: Callable[[float, np.ndarray, np.ndarray, np.ndarray, dict[str, Any] | None], object]
                 | None = None, caps: Caps | None = None, speech_prefix_gate: PrefixGate | None = None,
                 stream: WeightSink | None = None):
        self.bank = bank
        self.retarget = retarget
        self.gate = gate
        self.classifier = classifier
        self.speech_prefix_gate = speech_prefix_gate
        self.cfg = config or LiveConfig.load()
        self._options = self.cfg.synth_options()
        self.fps = float(bank.fps)
        self.names = check_servos(retarget, gate)
        self.frame_clock = frame_clock
        self.clock = clock
        self.observer = observer
        self.neutral = np.asarray(retarget.neutral_q_, dtype=float)
        self.idle = IdleMotion(self.names, self.neutral, self.cfg, self.fps)
        self.blend = Blend(len(self.names))
        # With the servos' caps (``names`` order), every frame is planned within them before the
        # gate (``CapFollower``), so the gate guards the motion instead of shaping it.
        self.follower = None if caps is None else CapFollower(caps, 1.0 / self.fps)
        if self.follower is not None:
            self.follower.reset(self.neutral)
        self.detector = EventDetector(fps=self.fps, **self.cfg.detect)
        self.mfcc = StreamingMfcc(bank.sr, bank.fps, bank.features)
        # the band level that confirms the detector's events ([detect] level_s > 0), frame for frame
        self.level = StreamingLevel(bank.sr, bank.fps, bank.features) if self.detector.reads_level else None
        self.times = StageTimes(STAGES)
        self._synths: dict[tuple[str, bool], FixedLagSynthesizer] = {}
        d = self.mfcc.dim
        # an onset is decided up to ``lookback`` frames after it (the attack; after digital silence,
        # a gated stretch and its mute): the preroll holds them
        self._event_buf = np.zeros((self.detector.max_event + self.detector.lookback + 1, d))
        self._preroll = np.zeros((self.detector.lookback + 1, d))
        self._first = max(3, int(round(self.cfg.first_s * self.fps)))
        # 0: no provisional choice; else the frames it is made on (the onset's preroll at least;
        # a classifier's clip statistics need 3)
        self._provisional = 0 if self.cfg.provisional_s <= 0 else \
            min(self._first, max(1 if classifier is None else 3, int(round(self.cfg.provisional_s * self.fps))))
        self._revise = max(1, int(round(self.cfg.revise_s * self.fps)))
        self._settle = int(round(self.cfg.settle_s * self.fps))
        self.events: list[EventRecord] = []
        self.t = 0
        self._reset_event()
        self._last_out = self.neutral.copy()
        self._recording: Recording | None = None
        self._executor: ThreadPoolExecutor | None = None
        self._output: MotionOutput | OutputProcess | None = None
        self._output_stats: dict[str, Any] | None = None
        self._t_rest = -float("inf")   # the last rest pose sent by the frame loop (_hold_rest)
        self._gestures: dict[str, OnsetGesture] = {}
        # ``stream`` (a tracks model): the synthesised channels themselves, per frame, cross-faded
        # where the servos are, to an engine (``nsa.live.stream``)
        self._channels: ChannelFrames | None = None
        if stream is not None:
            pre = bank.preprocessor
            if not isinstance(pre, TracksPreprocessor):
                raise InputError("streaming blendshape weights needs a tracks model (blendshapes); this one "
                                 "synthesises markers", field="stream")
            rest = bank_neutral_face(bank).ravel()
            self._channels = ChannelFrames(stream, rest, ChannelIdle.from_config(pre.channels_, rest, self.idle,
                                                                                 self.cfg))

    # -- selection and synthesis --------------------------------------------------------------
    def synth_for(self, model: str, fallback: bool = False) -> FixedLagSynthesizer:
        """The model's fixed-lag synthesiser, built once per session (its set-up is the costly
        part); ``fallback``: its state-means twin for audio far outside the model's."""
        key = (model, fallback)
        if key not in self._synths:
            self._synths[key] = self.synth_for(model).fallback() if fallback else \
                FixedLagSynthesizer(self.bank.model(model), self.bank.preprocessor, lag=self.cfg.lag,
                                    options=self._options)
        return self._synths[key]

    def gesture_for(self, model: str) -> OnsetGesture:
        if model not in self._gestures:
            self._gestures[model] = OnsetGesture(self.bank.model(model), self.bank.preprocessor, self.retarget)
        return self._gestures[model]

    def warm_up(self) -> None:
        """Build every model's synthesiser (and onset gesture) and run one selection before the
        stream starts, so the first onset pays no set-up cost."""
        for name in self.bank.names:
            self.synth_for(name)
            self.synth_for(name, fallback=True)
            if self._provisional:
                self.gesture_for(name)
        choose_model(self.bank, np.zeros((self._first, self.mfcc.dim)), self.classifier, self.cfg.bank_weight)

    def _reset_event(self) -> None:
        self._ev: EventRecord | None = None
        self._ev_len = 0
        self._synth: FixedLagSynthesizer | None = None
        self._synth_target: np.ndarray | None = None
        self._synth_frame: np.ndarray | None = None    # its last frame in the model's channels
        self._gesture: OnsetGesture | None = None
        self._gesture_pose: np.ndarray | None = None
        self._last_choice_len = 0
        # A selection running on the worker thread, and how many event frames it was given.
        self._pending: tuple[Future[_Selected], int] | None = None

    def _animates(self, choice: Choice) -> bool:
        return choice.model is not None and choice.confidence >= self.cfg.min_confidence \
            and choice.action != "other"

    def _select_job(self, A: np.ndarray, current: tuple[str | None, str | None]) -> _Selected:
        """Worker side: choose, and if the model or how it renders changes (the state-means
        fallback for audio far outside the model's, ``OOD_FALLBACK_FRACTION``, as replay does),
        run its synthesiser over the event so far (the costly part: scoring every model and
        catching up). Touches only a synthesiser other than ``current`` (model, synthesis), which
        the frame loop is not using. The provisional choice on an onset's first few frames never
        falls back: an onset's transient is no evidence about the voice, and the fallback would cut
        the onset gesture short."""
        t0 = time.perf_counter()
        choice = choose_model(self.bank, A, self.classifier, self.cfg.bank_weight)
        talking = None
        if self.speech_prefix_gate is not None and choice.action in ACTIONS:
            # the event's first frames do not change as it grows: once a prefix gates, it gates
            # at every later revision
            talking = self.speech_prefix_gate.gated_at(A)
            if talking is not None:
                choice = dataclasses.replace(choice, action="other", model=None, confidence=1.0 - choice.confidence,
                                             ranked=())  # as the classifier's own gate leaves it
        synth, out, ood, how = None, None, None, None
        if self._animates(choice):
            assert choice.model is not None
            ood = far_fraction(self.bank.model(choice.model), A)
            how = FALLBACK if ood > OOD_FALLBACK_FRACTION and len(A) >= self._first else SYNTHESIS
            if (choice.model, how) != current:
                synth = self.synth_for(choice.model, fallback=how == FALLBACK)
                synth.reset()
                for a in A:
                    m = synth.push(a)
                    out = m if m is not None else out
        return choice, synth, out, ood, how, time.perf_counter() - t0, talking

    def _submit_choice(self, inline: bool = False) -> None:
        assert self._ev is not None
        self._last_choice_len = self._ev_len
        A = self._event_buf[:self._ev_len].copy()
        if self._executor is None or inline:
            fut: Future[_Selected] = Future()
            fut.set_result(self._select_job(A, (self._ev.model, self._ev.synthesis)))
        else:
            fut = self._executor.submit(self._select_job, A, (self._ev.model, self._ev.synthesis))
        self._pending = (fut, len(A))

    def _apply_choice(self, fut: Future[_Selected], n_done: int) -> None:
        ev = self._ev
        assert ev is not None
        choice, synth, out, ood, new_how, seconds, talking = fut.result()
        self.times.record("select", seconds)
        if talking is not None and ev.speech_prefix_s is None:
            ev.speech_prefix_s = talking
        ev.choices.append({"at_s": (ev.onset_frame + n_done) / self.fps,
                           "applied_at_s": (ev.onset_frame + self._ev_len) / self.fps, **choice.to_dict(),
                           "ood_fraction": ood})
        new_model = choice.model if self._animates(choice) else None
        if ev.model is not None and new_model != ev.model:
            ev.revisions += 1
        ev.action, ev.confidence, ev.ood_fraction = choice.action, choice.confidence, ood
        if (new_model, new_how) == (ev.model, ev.synthesis):
            return
        prev = ev.model
        ev.model, ev.synthesis = new_model, new_how
        self._synth, self._synth_target, self._synth_frame = synth, None, None
        self._gesture = self._gesture_pose = None
        if synth is not None:
            # Frames that arrived while the worker ran (a few) are fed here; the current frame
            # (the last one buffered) is pushed by the caller as usual.
            for a in self._event_buf[n_done:self._ev_len - 1]:
                m = synth.push(a)
                out = m if m is not None else out
            if out is not None:
                self._synth_target, self._synth_frame = self.retarget.markers_to_servos(out), out
            elif self._provisional and new_model is not None:
                # the lag has not produced a frame yet: the onset gesture fills it (the current
                # frame is pushed by the caller)
                self._gesture = self.gesture_for(new_model)
                self._gesture.start(self._event_buf[:self._ev_len - 1])
        if self._gesture is not None:
            n = self.cfg.blend_gesture_s if prev is None else self.cfg.blend_switch_s
        else:
            n = self.cfg.blend_in_s if prev is None else self.cfg.blend_switch_s
        self._start_blend(n)

    # -- one motion frame ------------------------------------------------------------------------
    def process_frame(self, a: np.ndarray, arrival: float, silent: bool = False,
                      level: float | None = None) -> np.ndarray:
        """Advance the state by one frame of MFCCs ``a`` and send one command; returns what the
        gate wrote (rad, ``names`` order). ``arrival``: when the frame's last audio came (NaN:
        unknown); ``silent``: the frame holds digital silence (``StreamingMfcc.silent``);
        ``level``: the frame's band level (``StreamingLevel``), which confirms the detector's events
        with ``[detect] level_s``; None without it."""
        t0 = self.clock()
        change = self._detect(a, silent, level)
        t = self._lap("detect", t0)
        if self._ev is not None and change != "offset":
            self._poll_selection()
            t = self._lap("select_wait", t)
            t = self._synthesise(a, t)
        if change == "offset" and self._ev is not None:
            self._end_event()
        sent = self._emit()
        t_sent = self._lap("gate", t)
        self.times.record("frame", t_sent - t0)
        if arrival == arrival:  # not NaN
            self.times.record("arrival_to_command", t_sent - arrival)
        if self.observer is not None:  # e.g. --view: (time s, MFCCs, target, sent, current event)
            self.observer(self.t / self.fps, a, self._last_out, sent,
                          None if self._ev is None else self._ev.to_dict(self.fps))
        self.t += 1
        if self.gate.fault is not None:
            raise _BackendFault(self.gate.fault.message)
        return sent

    def _lap(self, stage: str, since: float) -> float:
        now = self.clock()
        self.times.record(stage, now - since)
        return now

    def _detect(self, a: np.ndarray, silent: bool = False, level: float | None = None) -> str | None:
        """Push the frame to the detector; an onset opens an event with the frames that led to it."""
        det = self.detector
        change = det.push(a[0], silent, level)
        pre = self._preroll
        pre[:-1] = pre[1:]
        pre[-1] = a
        if change == "onset":
            n = min(det.t - det.onset_frame, len(pre))
            self._reset_event()
            self._ev = EventRecord(det.onset_frame)
            self._event_buf[:n] = pre[-n:]
            self._ev_len = n
        elif self._ev is not None and self._ev_len < len(self._event_buf):
            self._event_buf[self._ev_len] = a
            self._ev_len += 1
        return change

    def _poll_selection(self) -> None:
        """Apply a finished selection, or start one when the event has grown enough."""
        if self._pending is not None:
            if self._pending[0].done():
                (fut, n_done), self._pending = self._pending, None
                self._apply_choice(fut, n_done)
            return
        if self._last_choice_len == 0 and self._provisional:
            # the provisional choice, in line: a few frames score in a few ms, and a worker's
            # hand-off would cost a frame
            if self._ev_len >= self._provisional:
                self._submit_choice(inline=True)
                (fut, n_done), self._pending = self._pending, None  # type: ignore[misc]
                self._apply_choice(fut, n_done)
            return
        if self._last_choice_len < self._first:
            due = self._ev_len >= self._first
        else:
            due = self._ev_len <= self._settle and self._ev_len - self._last_choice_len >= self._revise
        if due:
            self._submit_choice()

    def _synthesise(self, a: np.ndarray, t: float) -> float:
        if self._synth is None:
            return t
        m = self._synth.push(a)
        t = self._lap("synth", t)
        if m is not None:
            self._synth_target, self._synth_frame = self.retarget.markers_to_servos(m), m
            if self._gesture is not None:  # the synthesised motion takes over from the gesture
                self._gesture = self._gesture_pose = None
                self._start_blend(self.cfg.blend_in_s)
            t = self._lap("retarget", t)
        elif self._gesture is not None:
            self._gesture_pose = self._gesture.push(a)
        return t

    def _end_event(self) -> None:
        # A selection still running for this event is dropped (its result is never applied).
        assert self._ev is not None
        self._ev.offset_frame = self.detector.offset_frame
        if len(self.events) < MAX_EVENTS_KEPT:
            self.events.append(self._ev)
        was_animated = self._ev.model is not None
        self._reset_event()
        if was_animated:
            self._start_blend(self.cfg.blend_out_s)

    def _start_blend(self, seconds: float) -> None:
        n = int(round(seconds * self.fps))
        self.blend.start(self._last_out, n)
        if self._channels is not None:
            self._channels.start_blend(n)

    def _emit(self) -> np.ndarray:
        """Blend towards this frame's target and send it through the gate."""
        if self._synth is not None:
            # Until the synthesiser's lag has produced a frame: the onset gesture, or else hold
            # the pose last sent.
            target = self._synth_target if self._synth_target is not None else \
                self._gesture_pose if self._gesture_pose is not None else self._last_out
        else:
            target = self.idle.pose(self.t)
        out = self.blend.apply(target)
        if self.follower is not None:
            out = self.follower.step(out)
        self._last_out[:] = out
        if self._output is not None:
            self._output.check()
            self._output.put(self.t, out)
            sent = out.copy()   # what was asked for; the gate bounds it on the output thread
        else:
            sent = send_frame(self.gate, out, self.frame_clock)
        if self._recording is not None:
            self._recording.add_frame(sent)
        if self._channels is not None:
            # the same sources in the model's channels: the synthesis, else the onset gesture's,
            # else (the lag not yet filled) the frame last sent; between events the rest pose
            if self._synth is None:
                frame = None
            elif self._synth_frame is not None:
                frame = self._synth_frame
            elif self._gesture is not None and self._gesture_pose is not None:
                frame = self._gesture.channels()
            else:
                frame = self._channels.last
            self._channels.emit(self.t, frame)
        return sent

    # -- the session ------------------------------------------------------------------------------
    def run(self, source: Source, *, duration_s: float | None = None, paced: bool = False,
            record: str | Path | None = None, stats_path: str | Path | None = None,
            progress: Callable[[str], None] | None = None) -> LiveResult:
        """Run until the source ends (or ``duration_s`` of audio, Ctrl-C, a lost device, a fault).

        ``paced=True`` polls the source on a ``CycleTimer`` (a microphone or a real-time file);
        otherwise frames are processed as fast as the source yields them.
        """
        if source.sample_rate != self.bank.sr:
            raise InputError(f"source rate {source.sample_rate} Hz differs from the bank's {self.bank.sr} Hz",
                             field="sample_rate")
        if isinstance(self.gate, ProcessGate) and not paced:
            raise ValueError("the output process sends in real time only: run paced")
        self._recording = Recording(self.names, self.bank.sr, self.fps) if record is not None else None
        max_frames = None if duration_s is None else int(round(duration_s * self.fps))
        # Paced, the loop polls the ring at half the audio block period, not once per motion
        # frame: a frame is processed as soon as its last block has arrived, so waiting for the
        # next tick adds at most ~2.7 ms (a frame-rate tick added up to 16.7 ms).
        timer = CycleTimer(min(1.0 / self.fps, source.blocksize / source.sample_rate) / 2) if paced else None
        # Paced, selection runs on a worker thread so a frame never waits for it; unpaced (audio
        # faster than real time) it runs in line, so results land at the same stream frame on
        # every run.
        if paced:
            # (the selection worker starts on first use, after the output has raised the frame
            # loop's priority; a real-time one it does not keep)
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="nsa-select",
                                                initializer=background_priority)
            if isinstance(self.gate, ProcessGate):
                self._output = self.gate.output
            elif self.cfg.output_hz > 0:
                self._output = MotionOutput(self.gate, self.cfg.output_hz, 1.0 / self.fps,
                                            delay_s=self.cfg.output_delay_s,
                                            realtime_priority=self.cfg.output_realtime)
        t_start = time.perf_counter()
        try:
            # Per-frame linear algebra is on 13-D vectors: BLAS threads only add hand-off latency
            # (measured 2.7x slower per clip with OpenBLAS's default threads on 2 shared cores).
            # The servos are connected and checked (the gate entered) before the audio starts,
            # so the first frames do not wait for the bus and pile up (the CLI has already
            # checked the microphone is there, before loading any model).
            if paced:
                # The models, the synthesisers and the bank are never collected: a full
                # collection would otherwise walk every one of them in the middle of a frame.
                gc.freeze()
            with threadpool_limits(limits=1, user_api="blas"), self.gate:
                if self._output is not None:
                    self._output.start()
                try:
                    if paced:
                        self._hold_rest()
                    source.start()
                    reason = self._stream(source, timer, max_frames)
                finally:
                    if self._output is not None:
                        self._output.stop()
                        self._output_stats = self._output.stats()
                        self._output = None
        finally:
            source.stop()
            if self._executor is not None:
                self._executor.shutdown(wait=True, cancel_futures=True)
                self._executor = None
        return self._finish(reason, time.perf_counter() - t_start, source, timer, record, stats_path,
                            progress)

    def _stream(self, source: Source, timer: CycleTimer | None, max_frames: int | None) -> str:
        """The loop; the ways it stops safely become the stop reason."""
        try:
            return self._loop(source, timer, max_frames)
        except KeyboardInterrupt:
            log.warning("interrupted: stopping safely")
            return "interrupted"
        except SourceLostError as e:
            log.error("%s: stopping safely", e)
            return f"source lost: {e}"
        except _BackendFault as e:
            log.error("backend fault (%s): stopping safely", e)
            return f"backend fault: {e}"
        except OutputStopped as e:
            log.error("%s: stopping safely", e)
            return f"backend fault: {e}"
        finally:
            if self._ev is not None and len(self.events) < MAX_EVENTS_KEPT:
                self.events.append(self._ev)
                self._reset_event()

    def _loop(self, source: Source, timer: CycleTimer | None, max_frames: int | None) -> str:
        hop = int(round(self.bank.sr / self.fps))
        buf = np.zeros(max(4 * hop, source.ring.capacity // 2), dtype=np.float32)
        if timer is None:
            buf = buf[:hop]  # unpaced: one hop at a time, so each frame's audio has just arrived
        else:
            timer.start()
        last_audio = time.monotonic()
        stall_s = FIRST_AUDIO_S
        while True:
            if max_frames is not None and self.t >= max_frames:
                return "duration"
            source.check()
            if timer is not None and self.t == 0:
                self._hold_rest()
            if self._read_pass(source, buf, max_frames):
                last_audio = time.monotonic()
                stall_s = SOURCE_STALL_S
            elif timer is not None:
                # No audio this pass: the gate's watchdog still runs (on the output thread when
                # there is one), so a stream that stalls without erroring eases the head to
                # neutral, not a held pose; a stall past SOURCE_STALL_S is a lost device.
                if self._output is None:
                    self.gate.tick()
                else:
                    self._output.check()
                # (audio waiting in the ring is no stall: this process itself was held up, a
                # stopped or descheduled process, and the device kept delivering)
                if time.monotonic() - last_audio > stall_s and source.ring.available == 0:
                    if stall_s == FIRST_AUDIO_S:
                        raise SourceLostError(f"the input delivered no audio in the {FIRST_AUDIO_S:g} s "
                                              "after it was opened")
                    raise SourceLostError(f"no audio for {SOURCE_STALL_S:g} s (the input stream stalled)")
            if source.finished:
                return "end of input"
            if timer is not None:
                timer.wait()

    def _hold_rest(self) -> None:
        """Before the first motion frame (a device may take seconds to deliver its first block):
        the rest pose the face starts from, to the gate, from this loop while it runs, so the
        gate's watchdog, armed when the servos were connected, does not trip on a wait that is no
        fault, and still trips if this loop hangs (``REST_FRAME``)."""
        if self._output is not None:
            self._output.check()
        now = time.monotonic()
        if now - self._t_rest < 1.0 / self.fps:   # once per motion frame period, as frames come
            return
        self._t_rest = now
        if self._output is not None:
            self._output.put(REST_FRAME, self._last_out)
        else:
            self.gate.send_array(self._last_out)

    def _read_pass(self, source: Source, buf: np.ndarray, max_frames: int | None) -> int:
        """Read what audio there is, and process every motion frame it completes; returns the
        number of samples read."""
        t0 = self.clock()
        n = source.read_into(buf)
        frames = self.mfcc.push(buf[:n])
        silent = self.mfcc.silent if self.detector.mute else None  # marks only for the opt-in mutes
        levels = None if self.level is None else self.level.push(buf[:n])
        if self._recording is not None:
            self._recording.add_audio(buf[:n])
        if len(frames):
            self.times.record("features", (self.clock() - t0) / len(frames))
        done0 = self.mfcc.frames_out - len(frames)
        for k, a in enumerate(frames):
            last_sample = int(frame_start(done0 + k + 1, self.bank.sr, self.fps)) - 1
            self.process_frame(a, source.ring.arrival_time(last_sample), silent is not None and bool(silent[k]),
                               None if levels is None else float(levels[k]))
            if max_frames is not None and self.t >= max_frames:
                break
        return n

    def _finish(self, reason: str, seconds: float, source: Source, timer: CycleTimer | None,
                record: str | Path | None, stats_path: str | Path | None,
                progress: Callable[[str], None] | None) -> LiveResult:
        stats = self.stats(source, timer)
        _warn_lost_input(stats["ring"], source.sample_rate)
        events = [e.to_dict(self.fps) for e in self.events]
        rec_path = None
        if record is not None and self._recording is not None:
            rec_path = str(self._recording.save(record, events, stats))
        result = LiveResult(reason, self.t, seconds, events, stats, rec_path)
        if stats_path is not None:
            write_text(stats_path, json.dumps(finite(result.to_json()), indent=2, default=json_default,
                                                   allow_nan=False))
        if progress:
            progress(f"stopped ({reason}) after {self.t} frames, {len(self.events)} events")
        return result

    def stats(self, source: Source | None = None, timer: CycleTimer | None = None) -> dict[str, Any]:
        out: dict[str, Any] = {"latency": self.times.to_dict(), "lag_frames": self.cfg.lag,
                               "lag_ms": self.cfg.lag * 1e3 / self.fps, "fps": self.fps}
        if timer is not None:
            out["timer"] = timer.stats()
        if self._output_stats is not None:
            out["output"] = self._output_stats
        if source is not None:
            out["ring"] = source.ring.stats()
            if source.info is not None:
                out["input"] = source.info
        out["gate"] = self.gate.stats.as_dict()
        if self._channels is not None:
            out["stream"] = self._channels.stats()
        fault = self.gate.fault
        out["fault"] = None if fault is None else vars(fault)
        return out

    def recorded_servos(self) -> np.ndarray:
        """The commands sent so far (T, n) rad in ``names`` order (needs ``run(record=...)``)."""
        if self._recording is None:
            return np.zeros((0, len(self.names)))
        return self._recording.servos()


def _warn_lost_input(ring: dict[str, int], sample_rate: int) -> None:
    """One line when audio was lost on the way in: the ring dropped blocks (the frame loop fell
    behind) or the device flagged an input overflow (its own buffer ran over)."""
    if ring["overflows"]:
        log.warning("audio input: %d blocks (%.2f s of audio) dropped because the frame loop fell behind "
                    "the device (ring full)", ring["overflows"], ring["dropped_samples"] / sample_rate)
    if ring.get("input_overflows"):
        log.warning("audio input: the device reported %d input overflows (audio lost before nsa got it)",
                    ring["input_overflows"])


def bank_neutral_face(bank: ModelBank) -> np.ndarray:
    """The bank's neutral face (30, 3) mm: the per-marker median of its training frames, in the
    space its synthesised markers live in; re-aims a retarget at the bank's output. A tracks
    bank's is (C, 1) in its channels' units: 0 for an ARKit blendshape (ARKit defines 0 as the
    neutral expression; the median of laughs and yawns left the jaw 15 % open at rest), the
    per-channel median for any other channel (head/eye rotations, EMA coordinates)."""
    V = np.concatenate([bank.model(n).train_visual_ for n in bank.names])
    X = bank.preprocessor.inverse(V)
    pre = bank.preprocessor
    if not isinstance(pre, TracksPreprocessor):
        return estimate_neutral(X)
    rest = np.median(X, axis=0)
    rest[[j for j, c in enumerate(pre.channels_) if arkit_name(c) is not None]] = 0.0
    return rest
