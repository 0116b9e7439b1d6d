"""Replay a recorded clip: offline synthesis, then playback on a backend in sync with the audio.

Offline (the whole clip is known): the live event detector segments the clip, each event's
features choose its action and bank model (``nsa.live.choose.choose_model``) and are
synthesised with a blend of the action's near-tied models (``synthesize_event``); silence and
``other`` rest at the neutral face in the synthesis (the face file written, and ``nsa synth``'s),
and in playback get live's idle motion, breathing and blinks (``add_idle``; ``[idle]`` of
config/live.toml), cross-faded over the events' edges; the retarget maps the markers to servo angles (a tracks
bank's channels go through its tracks driver,
``nsa.retarget_tracks.TracksServos``). With ``caps`` the servo trajectory is first planned within
the servos' speed and acceleration caps (``nsa.motion.plan.plan_offline``, from the rest pose),
so the gate stays a backstop instead of shaping the motion. The trajectory is written (servo CSV
in radians with a header of servo names, markers as C3D or a tracks bank's channels as tracks
CSV) before anything moves, then played through the safety gate at the frame rate
(``nsa.live.drive.play_frames``), optionally with the audio (``play_audio`` is started at frame
0). The gate, the retarget and the audio player are passed in.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from nsa.arkit import clip_weights
from nsa.classify import ActionClassifier
from nsa.errors import InputError
from nsa.hmm.compensate import Compensation, blind_gate, choose_condition, compensate_model
from nsa.hmm.synth import OOD_FALLBACK_FRACTION, Frames, Synthesizer, combine_frames, far_fraction, options_for
from nsa.io.audio import load_audio
from nsa.io.mocap import Motion, Tracks, write_c3d, write_tracks
from nsa.io.servocsv import write_servo_csv
from nsa.live.channel_rank import dry_takes
from nsa.live.choose import Choice, blend, choose_model
from nsa.live.config import LiveConfig
from nsa.live.drive import play_frames
from nsa.live.motion import IdleMotion
from nsa.live.pipeline import bank_neutral_face, check_servos
from nsa.live.ports import Gate, ModelBank, Retargeter
from nsa.live.stream import ChannelIdle, WeightSink
from nsa.live.timing import CycleTimer, FrameClock
from nsa.markers import MARKER_NAMES
from nsa.motion.plan import Caps, plan_offline
from nsa.prep.tracks import TracksPreprocessor


_FADE = 6  # frames of cross-fade between rest and an animated event at each edge


@dataclass(frozen=True)
class Blend:
    """How replay blends an action's near-tied models (``nsa.live.choose.blend``): softmax
    ``temperature`` over their per-frame log-likelihoods (nats per frame), at most ``top_k``
    models, none below ``min_weight``. ``top_k = 1`` is the single best model."""
    temperature: float
    top_k: int
    min_weight: float

    def weights(self, choice: Choice) -> list[tuple[str, float]]:
        return blend(choice.ranked, self.temperature, self.top_k, self.min_weight)


# Chosen on a development set distinct from bench_channel's takes (bench/bench_channel.py --dev:
# take 10 of P03-P06, another noise seed, another room; its rule: the most degraded copies within
# 10 % of the pristine RMS without a worse pristine RMS), pooled over two runs of it, not on the
# bench; docs/results/channel_invariance.md. The per-frame log-likelihood gap to the second model
# is ~0.6 nats (median).
DEFAULT_BLEND = Blend(temperature=1.0, top_k=3, min_weight=0.05)
SINGLE_MODEL = Blend(temperature=1.0, top_k=1, min_weight=0.0)


def fade_weights(n: int) -> np.ndarray:
    """The weight (0..1) of an animated event's own motion on each of its ``n`` frames: a linear
    cross-fade of ``_FADE`` frames from the rest face at each edge, 1 between."""
    return np.minimum(1.0, np.minimum(np.arange(1, n + 1), np.arange(n, 0, -1)) / _FADE)


def event_weights(events: list[dict[str, Any]], fps: float, frames: int) -> np.ndarray:
    """Per frame of a clip, the weight of the animated events' motion (``fade_weights``; 0 in
    silence and in events not animated), from ``synthesize_clip``'s ``info["events"]``."""
    w = np.zeros(frames)
    for e in events:
        if e["animated"]:
            on, off = int(round(e["start_s"] * fps)), int(round(e["end_s"] * fps))
            w[on:off] = fade_weights(off - on)
    return w


def synthesize_event(bank: ModelBank, A: np.ndarray, choice: Choice, how: Blend = DEFAULT_BLEND,
                     compensation: Compensation | None = None,
                     recording: np.ndarray | None = None) -> tuple[Frames, np.ndarray, dict[str, Any]]:
    """One event's frames (head frame) from its MFCCs ``A`` and ``choice``, the markers replay
    plays (``Synthesizer.output``: posed by the head with ``options.head``), and what was used:
    ``model`` (the top model), ``models`` (name and weight of each model blended, weights summing
    to 1), ``ood_fraction`` (of the top model), ``synthesis`` and ``capped_frames`` (frames whose
    candidates were cut to ``SynthOptions.max_candidates``, over the models blended). avhmm+ of
    each model, averaged with the blend's weights and GV once on the average
    (``nsa.hmm.synth.combine_frames``); an event far outside the top model's audio is rendered as
    that model's state means instead (``OOD_FALLBACK_FRACTION``). ``compensation`` (opt-in):
    after the action, the models and their weights are chosen as without it, the event's room and
    noise are chosen by maximum likelihood (``nsa.hmm.compensate``) and every blended model
    synthesises from its training frames compensated for them (``used["compensation"]``); when
    no compensation wins, the synthesis is the uncompensated one bit for bit. A blind
    ``compensation`` estimates the room and noise from the whole ``recording``'s features (the
    event's own without it) against the bank's training takes (``nsa.hmm.compensate.BlindGate``)."""
    model = choice.model or bank.select(A)[0]
    ood = far_fraction(bank.model(model), A)
    opts = options_for("avhmm+")
    compensated: dict[str, Any] | None = None  # the fallback renders state means: nothing to compensate
    if ood > OOD_FALLBACK_FRACTION:
        syn = bank.synthesizer(model, opts)
        V = syn.state_means(A)
        frames = Frames(V, syn.to_markers(V), None)
        weights = [(model, 1.0)]
        synthesis = "fallback:state_means"
        capped = 0
    else:
        weights = how.weights(choice) if choice.model else [(model, 1.0)]
        if compensation is None:
            synths = [bank.synthesizer(n, opts) for n, _ in weights]
        else:
            gate = (blind_gate([bank.model(n) for n in bank.names], bank.features, bank.fps,
                               dry_voice_takes(bank) if compensation.null == "dry" else None)
                    if compensation.blind else None)
            cond, noise, chosen = choose_condition(bank.model(model), A, compensation, bank.features, bank.fps,
                                                   opts, gate, recording)
            synths = [Synthesizer(compensate_model(bank.model(n), cond, bank.features, bank.fps, noise),
                                  bank.preprocessor, opts) for n, _ in weights]
            compensated = chosen
        frames = combine_frames(synths, A, [w for _, w in weights])
        syn = synths[0]
        synthesis = "avhmm+"
        capped = sum(s.capped_frames for s in synths)
    used = {"model": model, "models": [{"name": n, "weight": w} for n, w in weights],
            "ood_fraction": ood, "synthesis": synthesis, "capped_frames": capped}
    if compensation is not None:
        used["compensation"] = compensated
    return frames, syn.output(frames), used


def dry_voice_takes(bank: ModelBank) -> list[np.ndarray]:
    """The features (as replay computes them) of the default corpus's takes without its channel
    model: a dry voice, the null of ``Compensation(null="dry")``; once per process."""
    return [A for _, A in dry_takes(bank)]


def synthesize_clip(bank: ModelBank, samples: np.ndarray, classifier: ActionClassifier | None = None,
                    bank_weight: float = 0.0, min_confidence: float = 0.0,
                    detect: Mapping[str, float] | None = None,
                    how: Blend = DEFAULT_BLEND,
                    compensation: Compensation | None = None) -> tuple[np.ndarray, dict[str, Any]]:
    """Markers (T, 30, 3) mm (a tracks bank: channels (T, C, 1)) for a mono clip at the bank's
    rate, and what was chosen.

    The live event detector segments the clip; each event gets its own action, model and
    confidence (``choose_model`` on the event's frames) and its own synthesis, a blend of the
    action's near-tied models (``synthesize_event``, ``how``); frames outside
    events, and events that are ``other``, below ``min_confidence`` or without a model, rest
    at the bank's neutral face. ``detect``: the event detector's settings (``[detect]`` of
    config/live.toml, with a speaker profile's room thresholds on top); without it the detector's
    defaults. ``info["events"]`` lists every event; the top-level fields are
    those of the first animated event (``action`` "none" when nothing was animated);
    ``info["capped_frames"]`` sums the animated events' capped frames. ``compensation``
    (opt-in, ``synthesize_event``): each animated event's room and noise compensation, recorded
    as the event's ``compensation`` (the condition chosen and the candidates compared).
    """
    from nsa.live.events import EventDetector, clip_events

    A = bank.audio_features(samples)
    fps = float(bank.fps)
    markers = np.repeat(bank_neutral_face(bank)[None], len(A), axis=0)
    t0 = time.perf_counter()
    events = []
    capped = 0
    first: dict[str, Any] | None = None
    detector = EventDetector(fps=fps, **dict(detect or {}))
    # (with the mutes' digital-silence marks and the band level that confirms, as [detect] asks)
    for ev in clip_events(samples, bank.sr, fps, A, bank.features, detector):
        Ae = A[ev.onset:ev.offset]
        choice = choose_model(bank, Ae, classifier, bank_weight)
        animated = (choice.model is not None and choice.action not in ("other", "unknown")
                    and choice.confidence >= min_confidence)
        if animated:
            _, X, used = synthesize_event(bank, Ae, choice, how, compensation, recording=A)
            capped += used["capped_frames"]
            w = fade_weights(len(X))
            markers[ev.onset:ev.offset] = w[:, None, None] * X + (1 - w[:, None, None]) * markers[ev.onset:ev.offset]
        else:
            model = choice.model or bank.select(Ae)[0]
            used = {"model": None, "models": [], "ood_fraction": far_fraction(bank.model(model), Ae),
                    "synthesis": None}
        row = {"start_s": ev.onset / fps, "end_s": ev.offset / fps, "action": choice.action,
               "confidence": float(choice.confidence), "animated": bool(animated),
               "model": used["model"], "ood_fraction": float(used["ood_fraction"]),
               "synthesis": used["synthesis"], "probs": choice.probs, "models": used["models"],
               "gated_by": choice.gated_by}
        if compensation is not None:
            row["compensation"] = used.get("compensation")
        events.append(row)
        if animated and first is None:
            first = row
    top = ({"action": first["action"], "model": first["model"], "confidence": first["confidence"],
            "probs": first["probs"], "models": first["models"]} if first else
           {"action": "none", "model": None, "confidence": 0.0, "probs": {}, "models": []})
    info = {**top, "frames": len(A), "synth_s": time.perf_counter() - t0, "events": events,
            "ood_fallback_fraction": OOD_FALLBACK_FRACTION, "blend": asdict(how),
            "capped_frames": capped}
    return markers, info


def replay(audio_path: str | Path, bank: ModelBank, retarget: Retargeter, gate: Gate, out_dir: str | Path, *,
           classifier: ActionClassifier | None = None, bank_weight: float = 0.0, paced: bool = True,
           play_audio: Callable[[np.ndarray, int], Any] | None = None,
           frame_clock: FrameClock | None = None, caps: Caps | None = None,
           detect: Mapping[str, float] | None = None, how: Blend = DEFAULT_BLEND,
           compensation: Compensation | None = None, stream: WeightSink | None = None,
           idle: LiveConfig | None = None, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Synthesise ``audio_path`` and play it through ``gate``; returns a JSON-able summary.
    ``caps`` (``gate.servo_names`` order): plan the trajectory within them first. ``how``: the
    blend of near-tied models (``SINGLE_MODEL``: the best model alone). ``compensation``: each
    event's models compensated for its room and noise (opt-in, ``synthesize_event``). ``stream``
    (a tracks bank): each played frame's channels, as written to ``tracks.csv``, after the frame
    is sent (``nsa.live.stream``: an engine previewing the clip in time with the head). ``idle``
    (``nsa replay`` passes config/live.toml): the servos between events breathe and blink as
    live's do (``add_idle``), and so does the stream when its ``rest`` is "idle"; the face file
    written (markers.c3d / tracks.csv) stays the synthesis, neutral between events."""
    names = check_servos(retarget, gate)
    say = progress or (lambda msg: None)
    with threadpool_limits(limits=1, user_api="blas"):  # small matrices: see nsa.live.pipeline
        audio = load_audio(audio_path, sr=bank.sr, min_duration_s=1.0 / bank.fps)  # no frame: nothing to play
        say(f"synthesising {audio.duration:.2f} s of {Path(audio_path).name}")
        markers, info = synthesize_clip(bank, audio.samples, classifier, bank_weight, detect=detect, how=how,
                                        compensation=compensation)
        duration = audio.duration
        # past the synthesis the samples are needed only to be played: unplayed, a long clip's
        # (0.19 MB a second at 48 kHz, 115 MB for ten minutes) are not held through the writes
        start_audio = None if play_audio is None else \
            (lambda f=play_audio, x=audio.samples, sr=audio.sr: f(x, sr))
        del audio
        q = retarget.markers_to_servos(markers)
        fps = float(bank.fps)
        prep = bank.preprocessor
        if stream is not None and not isinstance(prep, TracksPreprocessor):
            raise InputError("streaming blendshape weights needs a tracks model (blendshapes); this one "
                             "synthesises markers", field="stream")
        channels = None if not isinstance(prep, TracksPreprocessor) else clip_weights(prep.channels_,
                                                                                      markers[:, :, 0])
        shown = channels  # what the stream sends: the synthesis, with the idle between events
        w = event_weights(info["events"], fps, len(q))
        quiet = {"enabled": bool(idle is not None and idle.idle), "frames": 0, "blinks": 0}
        chan_idle = None
        if idle is not None and idle.idle:
            motion = IdleMotion(names, retarget.neutral_q_, idle, fps)
            if stream is not None and stream.rest == "idle" and channels is not None:
                shown = channels.copy()
                chan_idle = ChannelIdle.from_config(prep.channels_, bank_neutral_face(bank).ravel(), motion, idle)
            quiet.update(add_idle(q, w, motion, shown, chan_idle))
        if caps is not None:
            q = plan_offline(q, caps, 1.0 / fps, start=retarget.neutral_q_)
        out = Path(out_dir)
        servo_csv = write_servo_csv(out / "servos.csv", names, q, fps)
        if channels is not None:
            frames_file = {"tracks": str(write_tracks(out / "tracks.csv", Tracks(tuple(prep.channels_), channels,
                                                                                 fps)))}
        else:
            names_ = tuple(getattr(prep, "markers_", MARKER_NAMES))  # a reduced marker set's own
            frames_file = {"markers": str(write_c3d(out / "markers.c3d", Motion(names_, markers, fps)))}
        others = len(info["models"]) - 1
        chosen = (f"first: {info['action']} ({info['confidence']:.2f}) -> model {info['model']}"
                  f"{f' (+{others} blended)' if others > 0 else ''}" if info["model"] is not None
                  else "the face rests throughout")
        say(f"{len(info['events'])} event(s), {sum(e['animated'] for e in info['events'])} animated; "
            f"{chosen}; playing {len(q)} frames")
        timer = CycleTimer(1.0 / fps) if paced else None
        t0 = time.perf_counter()
        after = None if stream is None or shown is None else \
            (lambda k, s=shown: stream.put(k, s[k]))
        played = play_frames(gate, q, timer=timer, frame_clock=frame_clock,
                             on_start=start_audio,
                             after_frame=after)
        wall = time.perf_counter() - t0
    done = played.sent
    sent_csv = write_servo_csv(out / "servos_sent.csv", names, done, fps)
    lo, hi = retarget.limits_[:, 0], retarget.limits_[:, 1]
    ok = np.isfinite(done).all(axis=1)
    violations = int(np.sum((done[ok] < lo - 1e-9) | (done[ok] > hi + 1e-9)))
    summary = {"audio": str(audio_path), "duration_s": duration, **info,
               "frames_played": played.frames, "stop_reason": played.stop_reason or "end of clip",
               "wall_s": wall, "limit_violations": violations, "planned": caps is not None,
               "max_abs_sent_minus_target_rad":
                   float(np.nanmax(np.abs(done - q[:played.frames]))) if played.frames else 0.0,
               "files": {"servos": str(servo_csv), "servos_sent": str(sent_csv), **frames_file},
               "gate": gate.stats.as_dict(), "idle": quiet}
    if timer:
        summary["timer"] = timer.stats()
    if stream is not None:
        summary["stream"] = {**stream.stats(), "rest_frames": int(np.sum(w == 0.0)),
                             "idle_blinks": 0 if chan_idle is None else chan_idle.blinks}
    return summary


def add_idle(q: np.ndarray, w: np.ndarray, motion: IdleMotion, shown: np.ndarray | None = None,
             chan_idle: ChannelIdle | None = None) -> dict[str, int]:
    """Put ``motion`` (live's idle: breathing and blinks) on the servo frames ``q`` (T, n) rad, in
    place, where the animated events' weight ``w`` (``event_weights``) is below 1, weighted by
    1 - w: the idle alone between events and in ``other``, cross-faded with the event over its
    fade windows; frames with w == 1 are not touched. ``motion.pose`` is asked for exactly those
    frames in order, as live asks it for every frame it does not animate, so a seed gives the
    same blinks in replay as live on the same quiet frames. ``chan_idle`` (a stream's idle,
    ``nsa.live.stream.ChannelIdle`` on the same ``motion``) is put on ``shown`` (T, C) the same
    way. Returns how many frames got the idle and how many blinks began on them."""
    frames = blinks = 0
    blinking = False
    for t in np.flatnonzero(w < 1.0):
        k = 1.0 - w[t]
        q[t] += k * (motion.pose(int(t)) - motion.neutral)
        blink = motion.levels(int(t))[1] > 0.0
        blinks += blink and not blinking
        blinking = blink
        frames += 1
        if chan_idle is not None and shown is not None:
            shown[t] += k * (chan_idle.face(int(t)) - chan_idle.rest)
    return {"frames": frames, "blinks": int(blinks)}
