"""Writing a synthetic corpus: WAV + C3D + manifest.csv + corpus.json, built atomically."""

from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing as mp
import os
import shutil
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nsa.corpus.actions import ACTION_SCRIPTS, AU_NAMES
from nsa.corpus.channel import CHANNELS, apply_channel, draw_channel
from nsa.corpus.face import FaceModel, capture, pose_head
from nsa.corpus.performer import Performer, sample_performer
from nsa.corpus.voice import synthesize
from nsa.dataset import TakeRecord, write_manifest
from nsa.errors import InputError
from nsa.features import samples_for_frames
from nsa.io.atomic import write_text
from nsa.io.audio import save_audio
from nsa.corpus.tracks import TRACK_CHANNELS, controls_to_arkit
from nsa.corpus.versions import GENERATOR_VERSION
from nsa.io.mocap import Motion, Tracks, write_c3d, write_tracks
from nsa.markers import ACTIONS, MARKER_NAMES
from nsa.progress import Progress

log = logging.getLogger(__name__)

# Bump whenever generated data would change: default_corpus() keys its cache on it.
MOTIONS = ("markers", "tracks")


@dataclass(frozen=True)
class TakeSpec:
    perf_index: int
    action: str
    take: int
    seed: int
    fps: int
    sr: int
    noise_mm: float
    dropouts: float
    channel: str = "world"  # "world": a random recording chain per take (nsa.corpus.channel); "none"
    motion: str = "markers"  # "tracks": ARKit-style blendshape weights (nsa.corpus.tracks) instead of C3D

    @property
    def take_id(self) -> str:
        return f"P{self.perf_index + 1:02d}_{self.action}_{self.take:02d}"


def generate_take(spec: TakeSpec, perf: Performer | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """(audio (n,) float32, lab-frame markers (T, 30, 3) with NaN dropouts, info) of one take.

    Seeded by (seed, performer, action, take) only, so any take can be regenerated alone.
    """
    audio, x, _, info = generate_take_controls(spec, perf)
    return audio, x, info


def generate_take_controls(spec: TakeSpec, perf: Performer | None = None
                           ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], dict]:
    """``generate_take`` plus the face-rig controls per motion frame (``AU_NAMES`` -> (T,)
    activations the markers were made from): what ``nsa.corpus.tracks`` turns into blendshapes."""
    perf = perf or sample_performer(spec.perf_index, spec.seed)
    face = FaceModel(perf)
    rng = np.random.default_rng([spec.seed, spec.perf_index, ACTIONS.index(spec.action), spec.take, 0xA11])
    script = ACTION_SCRIPTS[spec.action](perf, rng)
    T = int(np.floor(script.duration * spec.fps))
    audio = synthesize(perf, script, spec.sr, samples_for_frames(T, spec.sr, spec.fps), rng)
    channel = None
    if spec.channel == "world":
        # Its own generator: the voice and face of a take are the same with or without a channel.
        ch_rng = np.random.default_rng([spec.seed, spec.perf_index, ACTIONS.index(spec.action),
                                        spec.take, 0xC4A])
        channel = draw_channel(ch_rng)
        audio = apply_channel(audio, spec.sr, channel, ch_rng)
    lag = perf.lag_s * float(np.clip(rng.normal(1.0, 0.15), 0.6, 1.4))
    tf = np.arange(T) / spec.fps + lag  # the face is ahead of the voice by `lag`
    tr = script.tracks
    au = {k: np.clip(np.interp(tf, script.t, tr[k]), 0.0, 1.2) for k in AU_NAMES}
    head = {k: np.interp(tf, script.t, tr[k]) for k in ("pitch", "yaw", "roll", "tx", "ty", "tz")}
    x = face.markers(au)
    x = pose_head(x, face.neck_pivot, head["pitch"], head["yaw"], head["roll"],
                  np.stack([head["tx"], head["ty"], head["tz"]], axis=1))
    # Where the performer stands in the capture volume: a fixed pose per take.
    one = np.ones(T)
    x = pose_head(x, np.zeros(3), one * rng.uniform(-0.1, 0.1), one * rng.uniform(-0.5, 0.5),
                  one * rng.uniform(-0.05, 0.05),
                  np.tile([rng.uniform(-250, 250), rng.uniform(1450, 1750), rng.uniform(-250, 250)], (T, 1)))
    x = capture(x, rng, spec.noise_mm, spec.dropouts)
    info = {"take_id": spec.take_id, "frames": T, "lag_s": lag, "events": script.events,
            "channel": None if channel is None else channel.to_dict()}
    return audio, x, au, info


def _write_take(args: tuple[TakeSpec, str]) -> tuple[TakeRecord, dict]:
    spec, folder = args
    root = Path(folder)
    perf = sample_performer(spec.perf_index, spec.seed)
    audio, x, controls, info = generate_take_controls(spec, perf)
    wav = save_audio(root / "audio" / f"{spec.take_id}.wav", audio, spec.sr)
    if spec.motion == "tracks":
        # The tracker's own noise, from its own generator: the take's voice and face are unchanged.
        rng = np.random.default_rng([spec.seed, spec.perf_index, ACTIONS.index(spec.action), spec.take, 0x7AC])
        motion = write_tracks(root / "motion" / f"{spec.take_id}.csv",
                              Tracks(TRACK_CHANNELS, controls_to_arkit(controls, rng), float(spec.fps)),
                              units="ARKit blendshape weight (0..1)")
    else:
        motion = write_c3d(root / "motion" / f"{spec.take_id}.c3d", Motion(MARKER_NAMES, x, float(spec.fps)))
    rec = TakeRecord(spec.take_id, perf.pid, perf.sex, spec.action, spec.take, wav, motion, float(spec.fps))
    return rec, info


def make_corpus(out: str | Path, performers: int = 8, takes: int = 8, seed: int = 0,
                actions: tuple[str, ...] = ACTIONS, fps: int = 60, sr: int = 48000,
                noise_mm: float = 0.3, dropouts: float = 1.5, workers: int | None = None,
                replace: bool = True, channel: str = "world", motion: str = "markers") -> Path:
    """Write ``performers`` x ``actions`` x ``takes`` takes into ``out`` and return ``out``.

    Built in a hidden sibling folder and renamed into place, so an interrupted build never looks
    complete. An existing corpus at ``out`` is replaced (``replace=False`` keeps it and discards
    the new build); any other non-empty folder is refused. ``channel="world"`` passes every take
    through a random recording chain (docs/CORPUS.md); ``"none"`` keeps the pristine audio.
    ``motion="tracks"`` writes each take's face as ARKit-style blendshape weights (a tracks CSV,
    ``nsa.corpus.tracks``) instead of a C3D of markers.
    """
    out = Path(out).resolve()
    if performers < 1 or takes < 1:
        raise InputError(f"need at least 1 performer and 1 take, got {performers} and {takes}")
    if motion not in MOTIONS:
        raise InputError(f"unknown motion {motion!r}; expected one of {', '.join(MOTIONS)}", field="motion")
    if channel not in CHANNELS:
        raise InputError(f"unknown channel {channel!r}; expected one of {', '.join(CHANNELS)}",
                         field="channel")
    unknown = [a for a in actions if a not in ACTION_SCRIPTS]
    if unknown:
        raise InputError(f"unknown action(s) {unknown}; expected some of {list(ACTION_SCRIPTS)}", field="actions")
    if out.exists() and any(out.iterdir()) and not (out / "corpus.json").is_file():
        raise InputError("folder exists and is not a corpus; choose an empty or new folder", path=out)
    tmp = out.parent / f".{out.name}.building-{os.getpid()}-{time.time_ns()}"
    tmp.mkdir(parents=True)
    started = time.perf_counter()
    try:
        specs = [TakeSpec(p, a, k, seed, fps, sr, noise_mm, dropouts, channel, motion)
                 for p in range(performers) for a in actions for k in range(1, takes + 1)]
        # Worker start-up costs about a second; below ~64 takes one process is as fast.
        n_workers = workers if workers is not None else (min(os.cpu_count() or 1, 4) if len(specs) >= 64 else 1)
        jobs = [(s, str(tmp)) for s in specs]
        step = max(1, len(jobs) // 10)
        results = []
        with contextlib.ExitStack() as stack:
            if n_workers > 1:
                # fork is cheapest and needs no import guard in the caller's script, but a child
                # forked while another Python thread holds a lock inherits it held: with threads
                # running, start workers from a clean forkserver instead.
                method = "fork" if threading.active_count() == 1 else "forkserver"
                ex = stack.enter_context(ProcessPoolExecutor(n_workers, mp_context=mp.get_context(method)))
                produced = ex.map(_write_take, jobs, chunksize=4)
            else:
                produced = map(_write_take, jobs)
            progress = stack.enter_context(Progress(f"corpus: writing {len(jobs)} takes", len(jobs)))
            for i, res in enumerate(produced, 1):
                results.append(res)
                progress.step()
                if i % step == 0 and i < len(jobs):
                    log.info("corpus: %d/%d takes (%.0f s)", i, len(jobs), time.perf_counter() - started)
        records = [r for r, _ in results]
        write_manifest(tmp, records)
        meta = {
            "generator": "nsa.corpus", "generator_version": GENERATOR_VERSION,
            "params": {"performers": performers, "takes": takes, "seed": seed, "actions": list(actions),
                       "fps": fps, "sr": sr, "noise_mm": noise_mm, "dropouts": dropouts,
                       "channel": channel, **({"motion": motion} if motion != "markers" else {})},
            "performers": [sample_performer(p, seed).to_dict() for p in range(performers)],
            "takes": [i for _, i in results],
            "build_seconds": round(time.perf_counter() - started, 3),
        }
        write_text(tmp / "corpus.json", json.dumps(meta, indent=1))
        if out.exists():
            if not replace and (out / "manifest.csv").is_file():
                shutil.rmtree(tmp)
                return out
            old = out.parent / f".{out.name}.old-{os.getpid()}-{time.time_ns()}"
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            try:
                os.replace(tmp, out)
            except OSError:
                if (out / "manifest.csv").is_file():  # another process finished the same build
                    shutil.rmtree(tmp, ignore_errors=True)
                    return out
                raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("corpus: %d takes written to %s in %.1f s", len(records), out, time.perf_counter() - started)
    return out
