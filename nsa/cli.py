"""The nsa command line: the one place that wires nsa, robot and sim together.

Each command is a thin handler ``cmd_<name>(args) -> int`` that imports its implementation
lazily (hardware, simulator and audio-device libraries are only loaded by the commands that
use them). Errors raised on purpose print as one line (``--debug`` shows tracebacks). Exit codes,
the same for every command: 0 done, 1 failed (bad input, an output refused, a device or servo
fault, a run that did not finish), 2 usage (argparse, contradictory options), 128 + the signal
when interrupted (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP). Outputs are checked before the work
starts (``nsa.io.outputs``): an existing output needs ``--force``, and a file nsa did not write
is never replaced.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
from collections.abc import Callable, Sequence
from typing import Any

from nsa.config import SYNTH_METHODS
from nsa.errors import NsaError, UsageError
from nsa.parallel import bound_thread_pools

log = logging.getLogger("nsa")


class _Stages:
    """The step ``nsa replay``/``nsa live`` is in, kept on ``args.run_stages``: a signal before the
    command has its own document still leaves one with ``--json`` (``stopped_document``; docs/JSON.md,
    "A run stopped before its document"), so a program driving nsa tells "stopped while the models
    loaded" (minutes on a first run) from a crash, and sees how far the run got."""

    def __init__(self, args: argparse.Namespace, command: str, first: str) -> None:
        self.command = command
        self.stage: str | None = first
        self.completed: list[str] = []
        args.run_stages = self

    def next(self, stage: str | None) -> None:
        """``stage`` begins and the current one is done; None: the command prints its own document."""
        if self.stage is not None:
            self.completed.append(self.stage)
        self.stage = stage

    def stopped_document(self, signum: int) -> dict[str, Any] | None:
        """The document of a run a signal stopped in the current stage (None: it has its own)."""
        if self.stage is None:
            return None
        return {"stopped": "signal", "signal": signal.Signals(signum).name, "stop_reason": "interrupted",
                "command": self.command, "stage": self.stage, "completed": list(self.completed)}


def _report(args: argparse.Namespace, obj: Any, *lines: str) -> None:
    """The one way a command prints its result: ``obj`` as one JSON document with ``--json``,
    else ``lines`` for a person."""
    if getattr(args, "json", False):
        from nsa import __version__
        from nsa.io.jsonable import finite, json_default  # numpy: not imported for `nsa --help`

        if isinstance(obj, dict):  # which nsa wrote it: a consumer tells an older nsa's keys by it
            obj = {**obj, "nsa_version": __version__}
        # strict JSON for other programs: a non-finite number (a lone model's margin) is null
        json.dump(finite(obj), sys.stdout, indent=2, sort_keys=True, default=json_default, allow_nan=False)
        sys.stdout.write("\n")
    else:
        for line in lines:
            print(line)




# --- commands -------------------------------------------------------------------------------
# Each section below belongs to one area; keep handlers thin and put the work in the package.

# [corpus] ------------------------------------------------------------------------------------
def cmd_corpus_make(args: argparse.Namespace) -> int:
    import time

    from nsa.corpus import make_corpus
    from nsa.dataset import Dataset

    import os
    import shutil
    from pathlib import Path

    from nsa.io.outputs import output_folder

    plan = output_folder(args.out, force=args.force, writes=CORPUS_WRITES, flag="OUT")
    out = Path(args.out).resolve()
    # Built beside OUT, then moved in file by file: a user's files in OUT stay.
    build = out.parent / f".{out.name}.new-{os.getpid()}-{time.time_ns()}"
    t0 = time.perf_counter()
    try:
        make_corpus(build, performers=args.performers, takes=args.takes, seed=args.seed,
                    workers=args.workers, channel="none" if args.clean else args.channel,
                    motion=args.motion)
        plan.publish(build)
    finally:
        shutil.rmtree(build, ignore_errors=True)
    ds = Dataset.load(out)
    summary = {"out": str(out), "takes": len(ds), "performers": ds.performers, "actions": ds.actions,
               "seconds": round(time.perf_counter() - t0, 2)}
    _report(args, summary, f"wrote {len(ds)} takes ({len(ds.performers)} performers x "
                           f"{len(ds.actions)} actions) to {out} in {summary['seconds']} s")
    return 0


CORPUS_WRITES = ("audio/*", "motion/*", "manifest.csv", "corpus.json")


def cmd_corpus_show(args: argparse.Namespace) -> int:
    from nsa.io.outputs import output_file
    from nsa.research.plots import corpus_show

    output = output_file(args.output, default_name="take.png", suffixes=(".png",), force=args.force)
    summary = corpus_show(args.take, output, args.data)
    _report(args, summary, f"wrote {summary['output']}")
    return 0


# [hmm] ---------------------------------------------------------------------------------------
def cmd_train(args: argparse.Namespace) -> int:
    from nsa.dataset import Dataset
    from nsa.hmm.train import train_bank
    from nsa.parallel import cluster, jobs_for

    from nsa.io.outputs import output_file

    # .npz: that file; anything else: a folder, with the bank file inside it
    target = args.output if str(args.output).endswith(".npz") else f"{args.output}/"
    output = output_file(target, default_name="bank.npz", suffixes=(".npz",), force=args.force)
    with cluster(args.cluster):
        bank = train_bank(Dataset.load(args.data), args.mode, args.states, args.seed,
                          n_jobs=jobs_for(2, args.cluster))
    summary = bank.save_as(output)
    _report(args, summary, f"trained {summary['models']} model(s) ({summary['mode']}, "
                           f"K={args.states}) in {summary['train_seconds']:.1f} s -> {summary['output']}"
                           + (" (alignment skipped: align = none)" if summary["alignment"] == "none" else ""))
    return 0


def cmd_adapt(args: argparse.Namespace) -> int:
    from nsa.hmm.adapt import adapt_bank
    from nsa.hmm.bank import Bank
    from nsa.hmm.train import is_default_model, resolve_bank
    from nsa.io.outputs import output_file

    target = args.output if str(args.output).endswith(".npz") else f"{args.output}/"
    if not 0 < args.relevance < float("inf"):  # 0 divides by zero in an unvisited state; < 0 is no prior
        raise UsageError(f"--relevance needs a positive number of frames per state, got {args.relevance:g}")
    output = output_file(target, default_name="bank.npz", suffixes=(".npz",), force=args.force)
    if is_default_model(args.bank):  # 'default-tracks' too: an avatar's blendshape bank adapted to its voice
        bank = resolve_bank(args.bank)
    else:
        from nsa.app.front_end_note import say_front_end

        bank = Bank.load(args.bank)
        say_front_end(bank, args.bank)
    adapted, summary = adapt_bank(bank, args.audio_dir, relevance=args.relevance)
    summary["output"] = str(adapted.save(output))
    _report(args, summary, f"adapted {summary['models_adapted']} of {len(bank)} models to "
                           f"{summary['clips']} clips ({summary['labelled']} labelled) in "
                           f"{summary['seconds']:.1f} s -> {summary['output']}")
    return 0


def cmd_synth(args: argparse.Namespace) -> int:
    from nsa.app.synthesize import synthesize_file

    from nsa.io.outputs import output_file

    output = output_file(args.output, default_name="motion.c3d", suffixes=(".c3d", ".csv", ".tsv"),
                         force=args.force)
    profile = None
    if not args.no_profile:
        from nsa.profile import Profile, active_profile

        profile = Profile.load(args.profile) if args.profile else active_profile()
        if profile is not None:
            _check_profile_detector(profile)
    summary = synthesize_file(args.model, args.audio, output, args.method, args.model_name,
                              whole_clip=args.whole_clip, detector=args.detector, profile=profile,
                              profile_named=bool(args.profile), compensate=args.compensate,
                              live_link=args.live_link)
    if summary["profile"] is not None and profile is not None:
        print(f"nsa: using {profile.describe()}; --no-profile to run without it", file=sys.stderr)
    elif summary["profile_skipped"]:
        print(f"nsa: {summary['profile_skipped']} ({args.model}); not used", file=sys.stderr)
    if summary["segmentation"] == "events":
        animated = [e for e in summary["events"] if e["animated"]]
        what = (f"{len(summary['events'])} event(s), {len(animated)} animated"
                + (f": {', '.join(e['action'] for e in animated)}" if animated else ""))
    else:
        what = f"model {summary['model']} (action {summary['action']})"
    _report(args, summary, f"{summary['frames']} frames ({summary['duration_s']:.2f} s), {what} -> "
                           f"{summary['output']}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from nsa.parallel import cluster, jobs_for
    from nsa.research.evaluate import run_eval, run_real_audio

    from nsa.io.outputs import report_file

    report_file(args.json_file, "--json")
    report_file(args.md_file, "--md")
    command = "nsa " + " ".join(sys.argv[1:]) if sys.argv[1:2] == ["eval"] else None
    if args.real_audio:
        res = run_real_audio(args.real_audio, args.model, args.json_file, args.md_file, command)
        _report(args, {k: v for k, v in res.items() if k != "rows"},
                f"{res['clips']} clips: all finite {res['all_finite']}, all in the training range "
                f"{res['all_in_range']}; action accuracy {100 * res['action_accuracy']:.1f}% "
                f"over {res['scored_clips']} clips (chance {100 * res['chance']:.0f}%)")
        return 0
    if args.select_plus:
        from nsa.research.evaluate import run_select_plus

        if not args.data:
            raise UsageError("--select-plus needs DATA: a development corpus, not the evaluation one")
        rows = run_select_plus(args.data, args.json_file, args.md_file, args.jobs, command)
        for r in rows:
            print(f"{r['variant']:<28} T1 {r.get('T1_mean_rms_mm', float('nan')):.3f}  "
                  f"T3 {r.get('T3_mean_rms_mm', float('nan')):.3f}")
        return 0
    with cluster(args.cluster):
        res = run_eval(args.data, args.protocol, args.json_file, args.md_file,
                       jobs_for(args.jobs, args.cluster), command)
    columns = (("T1_mean_rms_mm", 6), ("T2_mean_rms_mm", 6), ("T3_best_mean_rms_mm", 8),
               ("T3_worst_mean_rms_mm", 9))
    tracks = res["kind"] == "tracks"

    def cell(v: float | None, w: int) -> str:
        """A cell with no takes (one take per performer x action leaves T1/T2 nothing to hold
        out) reads as the Markdown's "–", not "nan"."""
        return f"{v:>{w}.{4 if tracks else 2}f}" if v is not None and math.isfinite(v) else f"{'–':>{w}}"

    acc, beats = res["action_accuracy"], res["t3_best_beats_worst_fraction"]
    # best-LL = worst-LL in every cell: the other performers left one model per action, so no choice
    one_model = bool(res["t3_cells"]) and all(c["best_rms_mm"] == c["worst_rms_mm"] for c in res["t3_cells"])
    _report(args, {"summary": res["summary"], "t3_best_beats_worst_fraction":
                   res["t3_best_beats_worst_fraction"], "action_accuracy": res["action_accuracy"],
                   "kind": res["kind"], **({k: res[k] for k in ("channels", "per_channel")} if tracks else {})},
            f"{'method':<12} {'T1':>6} {'T2':>6} {'T3 best':>8} {'T3 worst':>9}  "
            f"(mean RMS, {'track units over ' + str(len(res['channels'])) + ' channels' if tracks else 'mm'})",
            *(f"{m:<12} " + " ".join(cell(s.get(k), w) for k, w in columns) for m, s in res["summary"].items()),
            (f"T3 best beats worst in {100 * beats:.0f}% of cells; " if math.isfinite(beats) and not one_model else
             "T3 best beats worst: – (each cell had one model to choose from); " if one_model else
             "T3 best beats worst: –; ")
            + (f"action accuracy {100 * acc:.1f}% on T1's held-out takes" if math.isfinite(acc) else
               "no T1/T2 scores: they hold out one take of each performer x action, and none has 2 or more"))
    return 0


# [sim] ---------------------------------------------------------------------------------------
def cmd_retarget_fit(args: argparse.Namespace) -> int:
    from nsa.errors import InputError
    from nsa.io.outputs import output_file, report_file
    from pathlib import Path

    from nsa.io.servocsv import is_servo_csv
    from nsa.markers import MARKER_NAMES
    from nsa.retarget import estimate_neutral
    from sim.playback import load_marker_file
    from sim.rig import FaceRig, fit_retarget

    output = output_file(args.output, default_name="retarget.npz", suffixes=(".npz",), force=args.force)
    report_file(args.md, "--md")
    rig = FaceRig.from_xml_path(None, args.rig)
    frames = neutral = None
    markers = MARKER_NAMES
    if (args.mapping or args.units) and not args.markers:
        raise InputError("--mapping and --units describe the --markers file; give one", field="--markers")
    if args.markers:
        if is_servo_csv(Path(args.markers), rig.config.servo_names):
            raise InputError("expected a marker file, got a servo trajectory", path=args.markers, field="--markers")
        # a reduced marker set fits the map on the rig's sites of those markers (nsa.retarget)
        frames, _, markers = load_marker_file(args.markers, rig.config, units=args.units, mapping=args.mapping)
        neutral = estimate_neutral(frames)
    ret = fit_retarget(rig, n_samples=args.samples, seed=args.seed, source_neutral=neutral, source_frames=frames,
                       markers=markers)
    path = ret.save(output)
    if args.md:
        from nsa.io.atomic import write_text
        from nsa.retarget import summary_markdown

        write_text(args.md, f"# Retarget fit\n\nMade by `nsa retarget fit -o {args.output} --samples {args.samples} "
                            f"--seed {args.seed}`.\n\n" + summary_markdown(ret.summary()))
    summary = {k: v for k, v in ret.summary().items() if k != "selection"} | {"path": str(path)}
    v = summary["validation"]
    _report(args, summary,
            f"retarget: {path} ({summary['kernel']}, smoothing {summary['smoothing']:g}, "
            f"{summary['pca_dims']} PCA dims, {summary['n_samples']} poses)",
            f"held-out joint error: median {v['median_rad']:.4f} rad, p95 {v['p95_rad']:.4f} rad",
            f"markers the rig cannot move: {', '.join(summary['markers_rig_cannot_move']) or 'none'}",
            *([f"markers not followed: {', '.join(summary['markers_not_followed']) or 'none'}"]
              if frames is not None else []),
            *([f"servos held at neutral (they move none of the file's {len(markers)} markers): "
               f"{', '.join(ret.servos_without_markers_)}"] if ret.servos_without_markers_ else []))
    return 0


def cmd_retarget_fit_tracks(args: argparse.Namespace) -> int:
    import numpy as np

    from nsa.dataset import Dataset
    from nsa.io.outputs import output_file
    from nsa.retarget import Retarget, estimate_neutral
    from nsa.retarget_tracks import TracksRetarget, paired_frames
    from sim.playback import to_head_frame
    from sim.rig import FaceRig, default_retarget

    output = output_file(args.output, default_name="tracks_retarget.npz", suffixes=(".npz",), force=args.force)
    rig = FaceRig.from_xml_path(None, args.rig)
    cfg = rig.config
    given = Retarget.load(args.retarget) if args.retarget else None

    def to_servos(markers: Any, names: tuple[str, ...], align: str) -> Any:  # as `nsa sim play` retargets a take
        marker_ret = given or default_retarget(cfg.path, markers=names)  # a reduced set: the rig's fit on its markers
        marker_ret.check_markers(names, "the marker data set")
        aligned = to_head_frame(markers, names, align)
        return marker_ret.with_source(estimate_neutral(aligned)).markers_to_servos(aligned)

    X, Q, channels, takes = paired_frames(Dataset.load(args.tracks_data), Dataset.load(args.markers_data),
                                          to_servos)
    ret = TracksRetarget(seed=args.seed).fit(channels, cfg.servo_names,
                                             np.array([[s.min, s.max] for s in cfg.servos]),
                                             np.array([s.neutral for s in cfg.servos]), X, Q)
    path = ret.save(output)
    summary = {k: v for k, v in ret.summary().items() if k != "selection"} | {
        "path": str(path), "takes": len(takes), "frames": int(len(X))}
    v = summary["validation"]
    _report(args, summary,
            f"tracks retarget: {path} ({summary['kernel']}, smoothing {summary['smoothing']:g}, "
            f"{len(channels)} channels -> {len(cfg.servo_names)} servos, {len(takes)} paired takes)",
            f"held-out joint error: median {v['median_rad']:.4f} rad, p95 {v['p95_rad']:.4f} rad")
    return 0


def cmd_sim_play(args: argparse.Namespace) -> int:
    from pathlib import Path

    from nsa.io.outputs import report_file

    report_file(args.render, "--render", suffix=".mp4", companions=RENDER_COMPANIONS)
    if args.render:
        import sim.gl  # noqa: F401 - the GL backend is chosen before mujoco loads
    from nsa.errors import InputError
    from nsa.prep.headframe import CANONICAL_FACE
    from nsa.retarget import Retarget, estimate_neutral
    from sim.playback import load_motion, play
    from sim.rig import FaceRig

    rig = FaceRig.from_xml_path(None, args.rig)
    tracks = _tracks_servos(args, rig.config)
    if tracks and (args.mapping or args.units):
        raise InputError("--mapping and --units are for a marker file, but this is a tracks file",
                         path=args.motion, field="--mapping" if args.mapping else "--units")
    layout = {"units": args.units, "mapping": args.mapping}  # the performer's capture: motion and --neutral
    motion, fps, kind, markers = (*tracks[:3], ()) if tracks else load_motion(args.motion, rig.config, **layout)
    neutral = None
    if args.tracks_map is not None and kind != "tracks":
        raise InputError("--tracks-map maps tracks, but this is a marker or servo file", path=args.motion,
                         field="--tracks-map")
    if kind == "markers":
        from nsa.retarget_tracks import is_tracks_retarget

        if args.retarget and is_tracks_retarget(args.retarget):
            raise InputError("a tracks retarget cannot map markers; give a marker retarget "
                             "(nsa retarget fit)", path=args.retarget, field="--retarget")
        if args.neutral == "canonical":
            from nsa.markers import indices

            neutral = CANONICAL_FACE[indices(markers)]
        elif args.neutral == "median":
            neutral = estimate_neutral(motion)
        else:  # a recording of the performer at rest (or any of their takes)
            rest, _, rest_kind, rest_markers = load_motion(args.neutral, rig.config, **layout)
            if rest_kind != "markers":
                raise InputError("expected a marker file", path=args.neutral, field="--neutral")
            if rest_markers != markers:
                raise InputError(f"the rest file has {len(rest_markers)} markers, the motion {len(markers)}; "
                                 "expected the same markers", path=args.neutral, field="--neutral")
            neutral = estimate_neutral(rest)
    marker_retarget = Retarget.load(args.retarget) if args.retarget and kind == "markers" else None
    report = play(motion, fps, rig=rig.config, retarget=marker_retarget,
                  source_neutral=neutral, lead_frames=args.lead_frames, refine_steps=args.refine,
                  plan=not args.no_plan, **({"markers": markers} if kind == "markers" else {}))
    summary = report.to_json() | {"motion": str(args.motion)} | ({"tracks": tracks[3]} if tracks else {})
    if args.render:
        from sim.render import plot_servos, render_video

        out = Path(args.render)
        summary["render"] = render_video(rig, report, out, sheet_path=out.with_name(out.stem + "_sheet.png"))
        summary["render"]["servo_plot"] = str(plot_servos(report, out.with_name(out.stem + "_servos.png")))
    tr, me = summary["tracking_mm"], summary["marker_error_mm"]
    _report(args, summary,
            f"played {summary['frames']} frames at {summary['fps']:g} fps, "
            f"{summary['real_time_factor']:.1f}x real time",
            f"tracking (achieved vs target pose): rms {tr['rms']:.2f} mm, p95 {tr['p95']:.2f} mm",
            *(["marker error (achieved vs input, rig space) rms mm: "
               + ", ".join(f"{g} {v:.2f}" for g, v in me["rms_by_group"].items())] if me else []),
            f"limit violations: {summary['limit_violations'] or 'none'}; "
            f"speed violations: {summary['speed_violations'] or 'none'}; "
            f"gate clips: {summary['gate']['clips_by_kind']}",
            *([f"video: {summary['render']['path']}"] if args.render else []))
    return 0


def _tracks_servos(args: argparse.Namespace, cfg: Any) -> tuple[Any, float, str, dict[str, Any]] | None:
    """A tracks file (``# kind: tracks``, or any CSV with ``--tracks-map``) as servo angles through
    the mapping table or a fitted tracks retarget (``nsa.retarget_tracks``); None for other files."""
    import numpy as np

    from nsa.io.mocap import declared_kind

    if args.tracks_map is None and declared_kind(args.motion) != "tracks":
        return None
    from nsa.prep.tracks import load_tracks
    from nsa.retarget_tracks import servos_from_tracks, tracks_driver

    driver = tracks_driver(args.retarget, args.tracks_map)
    tr = load_tracks(args.motion, fps=cfg.frame_rate)
    q, info = servos_from_tracks(tr.values, tr.names, driver, cfg.servo_names,
                                 np.array([[s.min, s.max] for s in cfg.servos]),
                                 np.array([s.neutral for s in cfg.servos]),
                                 [(c.name, c.terms, c.min) for c in cfg.constraints])
    return q, tr.fps, "tracks", info


# [robot] -------------------------------------------------------------------------------------
def cmd_devices(args: argparse.Namespace) -> int:
    from robot.devices import format_devices, list_devices

    info = list_devices()
    _report(args, info, format_devices(info))
    return 0


def _say(line: str) -> None:
    """One line on stderr. A stderr whose reader went away (journald restarted under a systemd
    service) loses the line, not the rest of the stop: the JSON, the outputs' record, the exit code."""
    try:
        print(line, file=sys.stderr, flush=True)
    except OSError:
        _drop_broken_stderr()


def _drop_broken_stderr() -> None:
    """A stderr whose reader went away keeps the lines it could not write (log lines too) in its
    buffer, and the interpreter's last flush of it would fail and exit 120 instead of nsa's code:
    point fd 2 at /dev/null so they drop (the Python docs' advice for a closed pipe)."""
    try:
        sys.stderr.flush()
        return
    except (OSError, ValueError):
        pass
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stderr.fileno())
        os.close(fd)
    except (OSError, ValueError):
        pass


def _say_torque(gate: Any, rig: Any) -> None:
    """The last line of every safe stop (stderr, so ``--json`` output stays one document)."""
    from robot.backend import torque_line

    _say(torque_line(gate.backend, rig.safety.safe_state, getattr(gate, "torque_on", None)))


def cmd_servo(args: argparse.Namespace) -> int:
    from robot.dynamixel import tools as servo_tools
    from robot.config import load_rig
    from robot.dynamixel.tables import HOST_BAUD_RATES

    if args.baud is not None and args.baud not in HOST_BAUD_RATES:
        raise UsageError(f"--baud {args.baud}: not a Dynamixel baud rate dynamixel_sdk can set; expected one of "
                         f"{', '.join(str(b) for b in HOST_BAUD_RATES)}")
    rig = load_rig(args.rig)
    res = _servo_action(servo_tools, rig, args)  # a bus failure: one line, exit 1 (main)
    _report(args, res, servo_tools.format_result(args.action, res))
    return 0 if res["ok"] else 1


def _servo_action(servo_tools: Any, rig: Any, args: argparse.Namespace) -> dict[str, Any]:
    if args.action == "scan":
        res = servo_tools.scan(rig, args.port, args.baud)
    elif args.action == "ping":
        res = servo_tools.ping(rig, args.port, args.baud, args.id, reboot=args.reboot)
    elif args.action == "reboot":
        res = servo_tools.reboot(rig, args.id, args.port, args.baud)
    elif args.action == "calibrate":
        res = servo_tools.calibrate(rig, args.port, args.baud, non_interactive=args.non_interactive,
                                    write_eeprom=args.write_eeprom, output=args.output)
    else:
        from robot.simulated.pty import serve

        res = serve(rig, args.baud, args.duration,
                    announce=lambda s: print(s, file=sys.stderr if args.json else sys.stdout, flush=True))
    return dict(res)


# [live] --------------------------------------------------------------------------------------
def _live_bank(model: str | None) -> Any:
    from nsa.hmm.train import is_default_model, resolve_bank

    if is_default_model(model):
        # default_bank says so itself when it trains (first use only); a cached bank loads in a second
        log.info("loading the %s model bank (built once on first use, then cached)", model or "default")
        return resolve_bank(model)
    from nsa.app.front_end_note import say_front_end

    bank = resolve_bank(model)
    say_front_end(bank, str(model))
    return bank


def _speech_prefix_gate(args: argparse.Namespace, profile: Any, cfg: Any) -> Any:
    """The default classifier's speech gate on onset prefixes when config/live.toml ``[select]
    speech_prefix_gate`` asks and the default classifier is the one in use (no profile, no
    ``--detector``); else None."""
    if not cfg.speech_prefix_gate or profile is not None or getattr(args, "detector", None):
        return None
    from nsa.hmm.bank_classifier import default_prefix_gate

    return default_prefix_gate(_live_bank(args.model))


def _with_background_gate(args: argparse.Namespace, profile: Any, cfg: Any, bank: Any, classifier: Any) -> Any:
    """``classifier`` with the default background gate (``nsa.background_gate``) when config/live.toml
    ``[select] background_gate`` asks and the default classifier is the one in use (no profile,
    no ``--detector``); else ``classifier`` as it is."""
    from nsa.hmm.bank_classifier import with_default_background_gate

    return with_default_background_gate(classifier, bank, cfg.background_gate, profile, getattr(args, "detector", None))


def _profile(args: argparse.Namespace) -> Any:
    """The speaker profile a command uses: ``--profile FILE``, else the active one (``nsa enroll
    --activate``), none with ``--no-profile``; one stderr line says which."""
    if getattr(args, "no_profile", False):
        return None
    from nsa.profile import Profile, active_profile

    profile = Profile.load(args.profile) if getattr(args, "profile", None) else active_profile()
    if profile is not None:
        _check_profile_detector(profile)
        print(f"nsa: using {profile.describe()}; --no-profile to run without it", file=sys.stderr)
    return profile


def _check_profile_detector(profile: Any) -> None:
    """A profile's detector settings must be ones this nsa's detector has: a newer nsa's profile may
    carry a setting it added, which would reach ``EventDetector`` as an unknown keyword (a traceback).
    Checked here, not in ``nsa.profile``: the core does not import ``nsa.live``."""
    import inspect

    from nsa.errors import NewerFileError
    from nsa.live.events import EventDetector
    from nsa.profile import REENROLL

    unknown = sorted(set(profile.detect) - (set(inspect.signature(EventDetector).parameters) - {"fps"}))
    if unknown:
        raise NewerFileError(f"made by a newer nsa (detector setting(s) {unknown} unknown here): upgrade nsa, "
                             f"or {REENROLL}", path=profile.path, field="detect")


def _bank_and_classifier(args: argparse.Namespace, profile: Any,
                         check: Callable[[Any], None] | None = None) -> tuple[Any, Any]:
    """The bank and the action classifier (``nsa.app.synthesize.bank_and_classifier``): the
    profile's bank (checked against ``--model`` when one is given), else ``--model`` or the
    default bank, which comes widened to the voice world. ``check(bank)`` runs before the
    classifier is loaded or trained (on a first run that takes minutes)."""
    from nsa.app.synthesize import bank_and_classifier
    from nsa.hmm.train import is_default_model

    if profile is None:
        bank = _live_bank(args.model)
        if check is not None:
            check(bank)
        return bank_and_classifier(bank, args.detector,
                                   default=(args.model or "default") if is_default_model(args.model) else None)
    if args.model:
        profile.check_bank(_live_bank(args.model), args.model)
    bank = profile.load_bank()
    if check is not None:
        check(bank)
    return bank_and_classifier(bank, getattr(args, "detector", None), profile.classifier)


REALTIME_ONLY = "--backend dynamixel runs in real time only (use --realtime or a microphone)"


def _check_bus_port(rig: Any, port: str | None) -> None:
    """--backend dynamixel: the serial port opens and every servo of the rig answers PING at the
    rig's baud rate, before the models load (a wrong adapter, baud rate or servo id used to be
    reported only after the synthesis)."""
    from nsa.live.output import FrameLoopPriority
    from robot.dynamixel.backend import DynamixelBackend

    # at the playout's priority (nsa.live.drive.play_frames): at normal priority beside two CPU
    # hogs servos that answer were reported as not answering PING
    prio = FrameLoopPriority()
    prio.raise_()
    try:
        DynamixelBackend(rig, port=port).check_reachable()
    finally:
        prio.restore()


def build_gate(name: str, rig: Any, port: str | None = None, *, realtime: bool = False) -> tuple[Any, Any]:
    """The safety gate over ``--backend`` NAME, and the frame clock the loop advances (None: the
    gate runs on the wall clock, or on the simulation's own time). The one place a backend is
    built with its clock: without ``realtime`` the sim runs on simulated time and the mock on a
    frame clock, so rate caps act per frame however fast the audio is read; with it both run on
    the wall clock (a paced live run's output thread writes between the frame loop's frames, and
    the loop no longer advances a frame clock: every write at one instant held the mock at
    neutral)."""
    import time

    from robot.safety import SafetyGate

    if name == "dynamixel":
        if not realtime:
            raise UsageError(REALTIME_ONLY)
        from robot.dynamixel.backend import DynamixelBackend

        return SafetyGate(DynamixelBackend(rig, port=port), rig, clock=time.monotonic), None
    if name == "sim":
        from sim.backend import SimBackend
        from sim.playback import gate_on_sim_time

        if realtime:
            return SafetyGate(SimBackend(rig, realtime=True), rig, clock=time.monotonic), None
        return gate_on_sim_time(SimBackend(rig)), None
    from nsa.live.timing import FrameClock
    from robot.simulated import MockBackend

    if realtime:
        return SafetyGate(MockBackend(rig), rig, clock=time.monotonic), None
    clock = FrameClock(rig.frame_rate)
    return SafetyGate(MockBackend(rig, clock=clock), rig, clock=clock), clock


def _live_gate(name: str, rig: Any, port: str | None, cfg: Any, fps: float, *, paced: bool) -> tuple[Any, Any]:
    """``build_gate`` for ``nsa live``: the Dynamixel bus is owned by an output process of its own
    (``nsa.live.output_process``), which builds the gate there with ``build_gate``; the other
    backends live in this process (the frame loop's output thread drives them)."""
    if name != "dynamixel" or not paced or cfg.output_hz <= 0:
        return build_gate(name, rig, port, realtime=paced)
    import functools

    from nsa.live.output_process import OutputSettings, ProcessGate
    from robot.backend import TorqueReport

    w = rig.safety.bus_watchdog_ms
    settings = OutputSettings(rate_hz=cfg.output_hz, frame_period_s=1.0 / fps, delay_s=cfg.output_delay_s,
                              realtime_priority=cfg.output_realtime, bus_watchdog_ms=w,
                              torque_unconfirmed=TorqueReport(len(rig.servos), (), rig.servo_names, int(w)))
    return ProcessGate(functools.partial(build_gate, name, rig, port, realtime=True), rig.servo_names,
                       settings), None


def _live_retarget(bank: Any, rig: Any, path: str | None = None, tracks_map: str | None = None) -> Any:
    """``--retarget FILE`` (loading it needs no MuJoCo, so a Dynamixel run never imports it), else
    the rig's default fit (``sim.rig``, cached); its warp re-aimed at the bank's neutral face.
    A tracks bank drives the servos through a tracks retarget file or a mapping table
    (``--tracks-map``, default config/arkit_map.toml)."""
    from nsa.live.pipeline import bank_neutral_face
    from nsa.prep.tracks import preprocessor_kind

    if preprocessor_kind(bank.preprocessor) == "tracks":
        import numpy as np

        from nsa.retarget_tracks import TracksServos, tracks_driver

        return TracksServos(tracks_driver(path, tracks_map), bank.preprocessor.channels_, rig.servo_names,
                            np.array([[s.min, s.max] for s in rig.servos]),
                            np.array([s.neutral for s in rig.servos]),
                            [(c.name, c.terms, c.min) for c in rig.constraints])
    if tracks_map is not None:
        from nsa.errors import InputError

        raise InputError("--tracks-map maps a tracks model's channels, but this model synthesises markers",
                         path=tracks_map, field="--tracks-map")
    from nsa.markers import MARKER_NAMES

    markers = tuple(getattr(bank.preprocessor, "markers_", MARKER_NAMES))  # a reduced set's own
    if path:
        from nsa.retarget import Retarget

        ret = Retarget.load(path)
    else:
        from sim.rig import default_retarget

        ret = default_retarget(rig.path, markers=markers)  # a reduced set: the rig's fit on its markers
    ret.check_markers(markers)
    return ret.with_source(bank_neutral_face(bank))


def _audio_player() -> Callable[[Any, int], Any]:
    from nsa.live.sources import import_sounddevice

    sd = import_sounddevice()
    return lambda samples, sr: sd.play(samples, sr)


def cmd_replay(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from nsa.io.audio import load_audio
    from nsa.live.replay import DEFAULT_BLEND, replay
    from nsa.motion.plan import Caps
    from robot.config import load_rig

    stages = _Stages(args, "replay", "checking the inputs")
    if args.fast and (args.backend == "dynamixel" or args.play_audio):
        raise UsageError("--fast cannot drive real servos or play audio; drop --fast")
    if args.blend is not None and args.blend < 1:
        raise UsageError(f"--blend needs at least 1 model, got {args.blend}")
    how = DEFAULT_BLEND if args.blend is None else replace(DEFAULT_BLEND, top_k=args.blend)
    from nsa.hmm.compensate import Compensation

    compensation = Compensation.parse(args.compensate) if args.compensate else None
    if args.render and args.backend == "dynamixel":
        raise UsageError("--render plays the clip on the simulated rig: use --backend sim or mock")
    if (args.render or args.view) and args.backend != "dynamixel":
        import sim.gl  # noqa: F401 - renders: the GL backend is chosen before mujoco loads
    from nsa.io.outputs import output_folder, report_file

    out_dir = output_folder(args.out, reuse=True, writes=REPLAY_WRITES, flag="--out")
    report_file(args.render, "--render", suffix=".mp4", companions=RENDER_COMPANIONS)
    rig = load_rig(args.rig)
    load_audio(args.audio, sr=None)  # a bad clip fails in one line before the bank is loaded or trained
    stream_to = _stream_target(args, args.fast)
    if args.backend == "dynamixel":
        _check_bus_port(rig, args.port)
    player = _audio_player() if args.play_audio else None
    from nsa.live.config import LiveConfig

    # the live path's detector and idle (a clip segments and rests as live's), read before any work
    live_cfg = LiveConfig.load(args.config)
    stages.next("loading the models")  # a first run trains the default classifier: minutes
    profile = _profile(args)
    # a bus too slow for the motion's frame rate is refused before the classifier trains
    bus_check = (lambda b: _replay_bus_check(rig, float(b.fps))) if args.backend == "dynamixel" else None
    streamable = None if stream_to is None else (lambda b: _check_streamable(b, stream_to[0]))
    checks = [c for c in (bus_check, streamable) if c is not None]
    bank, classifier = _bank_and_classifier(args, profile,
                                            (lambda b: [c(b) for c in checks]) if checks else None)
    classifier = _with_background_gate(args, profile, live_cfg, bank, classifier)
    detect = dict(live_cfg.detect)
    if profile is not None:  # the detector's thresholds for the room it was enrolled in
        detect = profile.detector_settings(detect)
    stages.next("loading the retarget")
    retarget = _live_retarget(bank, rig, args.retarget, args.tracks_map)
    stages.next("starting the backend")
    gate, clock = build_gate(args.backend, rig, args.port, realtime=args.backend == "dynamixel")
    view = _session_view(args, rig, retarget.servo_names)
    stream = _open_stream(stream_to, bank, args)
    try:
        shown = gate
        if view is not None:
            from nsa.app.view import ViewedGate, measure_from

            shown = ViewedGate(gate, view, float(bank.fps), measure_from(gate.backend, retarget.servo_names))
        stages.next("synthesising and playing")  # a signal while playing: replay's own document
        summary = replay(args.audio, bank, retarget, shown, args.out, classifier=classifier,
                         paced=not args.fast, play_audio=player, frame_clock=clock,
                         caps=Caps.from_servos(rig.servos), detect=detect, how=how,
                         compensation=compensation, stream=stream, idle=live_cfg, progress=log.info)
        if view is not None:  # the clip's level and the choice, on the same timeline
            import numpy as np

            energy = bank.audio_features(load_audio(args.audio, sr=bank.sr).samples)[:, 0]
            view.audio_levels(np.arange(len(energy)) / bank.fps, energy)
            view_replay_events(view, summary["events"])
    finally:
        if stream is not None:
            stream.close()
        _say_torque(gate, rig)
        if view is not None:
            view.close()
        out_dir.commit_new()
    if view is not None and view.path is not None:
        summary["files"]["view"] = str(view.path)
    if args.render:
        stages.next("rendering the video")
        summary["render"] = _render_replay(args, rig, bank, summary)
    stages.next(None)
    what = (f"{summary['action']} -> {summary['model']}" if summary["model"] is not None
            else f"nothing animated ({len(summary.get('events', []))} event(s))")
    wrote = [summary["files"]["servos"], summary["files"]["servos_sent"],
             summary["files"].get("markers") or summary["files"]["tracks"],
             *([summary["render"]["path"]] if args.render else [])]
    _report(args, summary,
            f"{summary['audio']}: {what}, {summary['frames_played']} frames on {args.backend} "
            f"({summary['stop_reason']}); wrote {', '.join(wrote)}")
    return 0 if summary["stop_reason"] == "end of clip" else 1


def _replay_bus_check(rig: Any, fps: float) -> None:
    """``nsa replay`` sends every motion frame, ``fps`` a second, whatever ``[rig].frame_rate``
    says (the backend checks its bus budget at that rate): refuse, before the synthesis, a bus that
    cannot carry that many. A lowered frame_rate used to pass the connect check and then flood the
    bus (frames queued, the Bus Watchdog fired, the run stopped on a bus-wide failure)."""
    from robot.dynamixel.budget import bus_budget
    from robot.errors import SafetyError

    # (no read deadline in replay: every read due runs in its frame, none waits for one with time)
    budget = bus_budget(rig, frame_rate=fps, postpone=False)
    if budget.worst_cycle_ms <= budget.period_ms:
        return
    baud = budget.min_baudrate()
    raise SafetyError(f"nsa replay sends each of the motion's {fps:g} frames a second, and {budget.n_servos} servos "
                      f"at {budget.baudrate} baud need {budget.worst_cycle_ms:.2f} ms a frame (a frame has "
                      f"{budget.period_ms:.2f} ms; [rig].frame_rate does not lower the rate replay sends at): "
                      f"{f'raise [bus].baudrate to {baud}, or ' if baud else ''}play the clip with nsa live "
                      f"--input-file CLIP --realtime, which sends at the rate the bus carries")


REPLAY_WRITES = ("servos.csv", "servos_sent.csv", "markers.c3d", "tracks.csv")
# nsa.hmm.compensate.Compensation.parse's kinds, named here so that building the parser loads no numerics
COMPENSATIONS = ("reverb", "reverb+noise", "noise", "blind", "blind+nn", "blind-dry", "blind-dry+nn")
# what --render writes beside its mp4 (sim.render: the contact sheet and the servo plot)
RENDER_COMPANIONS = ("{stem}_sheet.png", "{stem}_servos.png")
LIVE_RECORD_WRITES = ("audio.wav", "servos.csv", "session.json")
DEMO_WRITES = ("input.wav", "session/*", "live_stats.json", "demo.mp4", "contact_sheet.png", "servos.png",
               "events.png", "summary.json", "summary.md")


def _session_view(args: argparse.Namespace, rig: Any, names: Sequence[str]) -> Any:
    """``--view``: the rerun view of the session (None without it); the rig is rendered in it
    unless the head is a real one (a Dynamixel run never loads MuJoCo)."""
    if not getattr(args, "view", None):
        return None
    from nsa.app.view import SessionView

    renderer = None
    if args.backend != "dynamixel":
        def renderer() -> Any:
            from sim.render import PoseRenderer
            from sim.rig import FaceRig

            return PoseRenderer(FaceRig.from_xml_path(None, rig.path))
    return SessionView(args.view, names, renderer=renderer)


def view_replay_events(view: Any, events: Sequence[dict[str, Any]]) -> None:
    """``nsa replay --view``: each event's state at its start and its end on the session timeline
    (``other`` shown as not animated); one state at 0 s used to stand for the whole clip."""
    for e in events:
        view.rec.set_time("session_time", duration=float(e["start_s"]))
        view.event_state({"onset_s": e["start_s"], "action": e["action"], "confidence": e["confidence"],
                          "model": e["model"]})
        view.rec.set_time("session_time", duration=float(e["end_s"]))
        view.event_state(None)


def replay_labels(summary: dict[str, Any], end_s: float) -> list[Any]:
    """What ``nsa replay --render`` overlays: each animated event's action over its own span (the
    silence and ``other`` between them unlabelled, as they rest); one label for the whole clip only
    for a replay without events."""
    from sim.render import EventLabel

    if "events" not in summary:
        return [EventLabel(0.0, end_s, summary["action"], summary["confidence"], summary["model"])]
    return [EventLabel(e["start_s"], e["end_s"], e["action"], e["confidence"], e["model"])
            for e in summary["events"] if e["animated"]]


def _render_replay(args: argparse.Namespace, rig: Any, bank: Any, summary: dict[str, Any]) -> dict[str, Any]:
    """``nsa replay --render FILE``: what the gate sent, played on the simulated rig, as an mp4 with
    the clip's sound, each event's action/model overlaid, and target vs achieved markers beside it."""
    from pathlib import Path

    from nsa.io.audio import load_audio
    from nsa.io.servocsv import read_servo_csv
    from sim.playback import play
    from sim.render import plot_servos, render_video
    from sim.rig import FaceRig

    q, fps = read_servo_csv(summary["files"]["servos_sent"], rig.servo_names, [s.neutral for s in rig.servos])
    report = play(q, fps, rig=rig, plan=False)  # what the gate sent, already planned: shown as sent
    audio = load_audio(args.audio, sr=bank.sr)
    label = replay_labels(summary, report.sim_time_s)
    out = Path(args.render)
    rendered = render_video(FaceRig.from_xml_path(None, rig.path), report, out, audio=(audio.samples, audio.sr),
                            events=label, title=Path(args.audio).name,
                            sheet_path=out.with_name(out.stem + "_sheet.png"))
    rendered["servo_plot"] = str(plot_servos(report, out.with_name(out.stem + "_servos.png"), events=label))
    return rendered


def _bus_output_rate(cfg: Any, rig: Any) -> Any:
    """``cfg`` with ``[output] rate_hz`` lowered to what the Dynamixel bus budget carries (the
    output loop gives the backend a read deadline, so the reads that can wait take turns in the
    ticks' spare time: ``robot.dynamixel.budget``), never below the rig's frame rate."""
    import dataclasses

    from robot.dynamixel.budget import bus_budget

    if cfg.output_hz <= rig.frame_rate:
        return cfg
    budget = bus_budget(rig, frame_rate=cfg.output_hz)
    if budget.worst_cycle_ms <= budget.period_ms:
        return cfg
    hz = max(float(rig.frame_rate), float(math.floor(budget.max_frame_rate)))
    log.info("output rate %g Hz lowered to %g Hz: the bus needs %.2f ms per cycle at %d baud",
             cfg.output_hz, hz, budget.worst_cycle_ms, budget.baudrate)
    return dataclasses.replace(cfg, output_hz=hz)


def _stream_args(p: argparse.ArgumentParser, when: str) -> None:
    to = p.add_mutually_exclusive_group()
    to.add_argument("--live-link-udp", metavar="HOST[:PORT]",
                    help="also stream the synthesised ARKit blendshape weights of a tracks model as Live Link "
                         "Face UDP packets, one per motion frame, rest pose between events (Unreal's Live Link "
                         f"Face source listens on port 11111, the default; {when})")
    p.add_argument("--live-link-subject", default="nsa", metavar="NAME",
                   help="the subject name an engine lists the stream under (default: nsa)")
    to.add_argument("--vmc-udp", metavar="HOST[:PORT]",
                    help="or stream them by the VMC protocol (OSC) to a VTuber/avatar app's VMC receiver "
                         "(VSeeFace, VMagicMirror, Warudo, VNyan, EVMC4U, VMC4UE, VMC4B; port 39539, the "
                         f"default), one bundle per motion frame, rest pose between events ({when})")
    p.add_argument("--vmc-names", default="vrm0", metavar="SET",
                   help="the blendshape names sent by --vmc-udp: vrm0 (VRM 0.x presets A I U E O Blink Joy "
                        "Sorrow..., the default), vrm1 (VRM 1.0's aa ih ou ee oh blink happy sad...) or arkit "
                        "(ARKit's names, for perfect-sync avatars)")
    p.add_argument("--stream-rest", choices=("idle", "zero", "omit"), default=None,
                   help="what the stream sends between events: idle (the head's own breathing and blinks, at the "
                        "frames the head blinks), zero (every weight 0) or omit "
                        "(--vmc-udp only: the blink presets never sent, so the app's own auto-blink keeps them); "
                        "default: config/live.toml [idle] stream_rest, idle")


def _stream_target(args: argparse.Namespace, faster_than_real_time: bool) -> tuple[str, str, int, str] | None:
    """The stream asked for, (flag, host, port, rest), checked before any work; None without one."""
    flag, text = ("--live-link-udp", args.live_link_udp) if args.live_link_udp is not None else \
        ("--vmc-udp", args.vmc_udp)
    if text is None:
        return None
    if faster_than_real_time:
        raise UsageError(f"{flag} streams in real time only (use --realtime or a microphone; "
                         "nsa replay: drop --fast)")
    from nsa.live.config import LiveConfig
    from nsa.live.stream import NO_OMIT, parse_target

    rest = args.stream_rest or LiveConfig.load(getattr(args, "config", None)).stream_rest
    if flag == "--live-link-udp":
        if rest == "omit":
            raise UsageError(NO_OMIT)
        return (flag, *parse_target(text), rest)
    from nsa.live.stream_vmc import NAME_SETS, RECEIVER, VMC_PORT

    if args.vmc_names not in NAME_SETS:
        raise UsageError(f"--vmc-names takes one of {', '.join(NAME_SETS)}, got {args.vmc_names!r}")
    return (flag, *parse_target(text, VMC_PORT, flag, RECEIVER), rest)


def _open_stream(target: tuple[str, str, int, str] | None, bank: Any, args: argparse.Namespace) -> Any:
    if target is None:
        return None
    flag, host, port, rest = target
    channels = bank.preprocessor.channels_
    if flag == "--vmc-udp":
        from nsa.live.stream_vmc import VmcUdp

        return VmcUdp(host, port, channels, args.vmc_names, rest=rest)
    from nsa.live.stream import LiveLinkUdp

    return LiveLinkUdp(host, port, channels, bank.fps, subject=args.live_link_subject, rest=rest)


def _check_streamable(bank: Any, flag: str = "--live-link-udp") -> None:
    """A stream (``flag``): a tracks model of ARKit weights (and head/eye rotations); Live Link
    Face: at a rate it carries. Checked before the classifier loads or trains."""
    from nsa.io.mocap import check_live_link
    from nsa.prep.tracks import preprocessor_kind

    if preprocessor_kind(bank.preprocessor) != "tracks":
        from nsa.errors import InputError

        raise InputError("streams ARKit blendshape weights, so it needs a tracks model; this one synthesises "
                         "markers: train one on blendshapes (nsa corpus make OUT --motion tracks, nsa train "
                         "OUT -o BANK) or pass --model default-tracks", field=flag)
    if flag == "--live-link-udp":
        check_live_link(bank.preprocessor.channels_, bank.fps)
    else:
        from nsa.live.stream_vmc import VmcEncoder

        VmcEncoder(bank.preprocessor.channels_)   # refuses what it cannot send


def _event_lines(where: str | None, fps: float) -> Any:
    """``--events FILE|-``: the session's events as JSON lines while it runs (nsa.live.event_lines)."""
    if where is None:
        return None
    from nsa.live.event_lines import EventLines

    # a FIFO opens when its reader does: nsa waits for it here, before the session starts
    if where == "-":
        return EventLines(sys.stdout, fps)
    return EventLines(open(where, "w", encoding="utf-8"), fps, owns_out=True)


def _both(first: Callable[..., object], second: Callable[..., object]) -> Callable[..., None]:
    def both(*args: Any) -> None:
        first(*args)
        second(*args)
    return both


def cmd_live(args: argparse.Namespace) -> int:
    import dataclasses

    from nsa.live.config import LiveConfig
    from nsa.live.pipeline import LivePipeline
    from nsa.live.sources import MicSource, file_source
    from nsa.motion.plan import Caps
    from robot.config import load_rig

    stages = _Stages(args, "live", "checking the inputs")
    if args.view and args.backend != "dynamixel":
        import sim.gl  # noqa: F401 - the view renders the rig: GL is chosen before mujoco loads
    from nsa.io.outputs import output_folder, report_file

    if args.clip is not None:
        raise UsageError(f"nsa live takes a clip as --input-file {args.clip} (add --realtime to pace it); "
                         f"nsa replay {args.clip} plays it offline")
    record = output_folder(args.record, reuse=True, writes=LIVE_RECORD_WRITES, flag="--record") \
        if args.record else None
    report_file(args.stats, "--stats")
    if args.events == "-" and args.json:
        raise UsageError("--events - and --json both write to stdout: give --events a file (or a FIFO)")
    if args.events not in (None, "-"):
        report_file(args.events, "--events")
    rig = load_rig(args.rig)
    if args.lag is not None and args.lag < 0:  # a bad option value is usage (exit 2), before any work
        raise UsageError(f"--lag needs 0 or more frames, got {args.lag}")
    if args.backend == "dynamixel" and args.input_file is not None and not args.realtime:
        raise UsageError(REALTIME_ONLY)  # before the models load (the first time: minutes of training)
    stream_to = _stream_target(args, args.input_file is not None and not args.realtime)
    if args.backend == "dynamixel":
        _check_bus_port(rig, args.port)
    cfg = LiveConfig.load(args.config, **({"lag": args.lag} if args.lag is not None else {}))
    if args.backend == "dynamixel":
        cfg = _bus_output_rate(cfg, rig)
    if args.input_file is None:  # say "install PortAudio / plug in a mic" before loading models
        from nsa.live.sources import import_sounddevice, resolve_input_device

        resolve_input_device(import_sounddevice(), args.device)
    else:  # likewise a bad input file
        from nsa.io.audio import load_audio

        load_audio(args.input_file, sr=None)
    stages.next("loading the models")  # a first run trains the default classifier: minutes
    profile = _profile(args)
    bank, classifier = _bank_and_classifier(
        args, profile, None if stream_to is None else (lambda b: _check_streamable(b, stream_to[0])))
    classifier = _with_background_gate(args, profile, cfg, bank, classifier)
    if profile is not None:  # the detector's thresholds for the room it was enrolled in
        cfg = dataclasses.replace(cfg, detect=profile.detector_settings(cfg.detect))
    paced = args.input_file is None or args.realtime
    if args.input_file:
        source = file_source(args.input_file, bank.sr, realtime=args.realtime, blocksize=cfg.blocksize)
    else:
        source = MicSource(args.device, bank.sr, blocksize=cfg.blocksize, ring_seconds=cfg.ring_seconds)
    stages.next("loading the retarget")
    retarget = _live_retarget(bank, rig, args.retarget, args.tracks_map)
    stages.next("starting the backend")
    gate, clock = _live_gate(args.backend, rig, args.port, cfg, float(bank.fps), paced=paced)
    view = _session_view(args, rig, retarget.servo_names)
    observer = None
    if view is not None:
        from nsa.app.view import measure_from

        measure = measure_from(gate.backend, retarget.servo_names)

        def observer(t: float, a: Any, target: Any, sent: Any, event: Any) -> None:
            view.frame(t, target, sent, measure(), energy=float(a[0]), event=event)
    event_lines = _event_lines(args.events, float(bank.fps))
    if event_lines is not None:
        observer = event_lines if observer is None else _both(observer, event_lines)
    stream = _open_stream(stream_to, bank, args)
    pipe = LivePipeline(bank, retarget, gate, classifier=classifier, config=cfg,
                        frame_clock=clock, observer=observer, caps=Caps.from_servos(rig.servos),
                        speech_prefix_gate=_speech_prefix_gate(args, profile, cfg), stream=stream)
    if event_lines is not None:
        event_lines.attach(pipe)
    stages.next("warming up")
    pipe.warm_up()
    log.info("live: %s -> %s%s (lag %d frames); Ctrl-C stops safely",
             args.input_file or f"input device {args.device or 'default'}", args.backend,
             "" if stream is None else f" and {stream.encoder.protocol} UDP to {stream.target}", cfg.lag)
    result = None
    stages.next("running")  # a signal while running: the run's own document
    try:
        result = pipe.run(source, duration_s=args.duration, paced=paced, record=args.record,
                          stats_path=args.stats, progress=log.info)
    finally:
        if stream is not None:
            stream.close()
        _say_torque(gate, rig)
        if event_lines is not None:
            event_lines.close(None if result is None else result.stop_reason)
        if view is not None:
            view.close()
        if record is not None:
            record.commit_new()
    stages.next(None)
    lat = result.stats["latency"]["arrival_to_command"]
    timed = (f"block-to-command latency p50 {lat['p50_ms']:.2f} ms p95 {lat['p95_ms']:.2f} ms"
             if math.isfinite(lat["p50_ms"]) else "no frame timed (the input ended within its first frames)")
    lines = [f"{result.stop_reason}: {result.frames} frames, {len(result.events)} events; "
             f"{timed} (+ lag {result.stats['lag_ms']:.0f} ms)",
             *(f"  {ev['onset_s']:7.2f} s  {ev['action'] or '-':7s} {ev['model'] or '(not animated)'}"
               for ev in result.events)]
    if args.events == "-":   # stdout holds the event lines alone: the summary for a person on stderr
        for line in lines:
            _say(line)
    else:
        _report(args, result.to_json(), *lines)
    if result.stop_reason == "interrupted":
        return 130
    return 0 if result.stop_reason in ("end of input", "duration") else 1


def cmd_enroll(args: argparse.Namespace) -> int:
    import getpass
    from pathlib import Path

    from nsa.app.enroll import (FileFeed, MicFeed, Session, folder_prompts, make_profile, report_lines,
                                session_prompts, terminal_ask)
    from nsa.live.config import LiveConfig
    from nsa.paths import user_config_dir
    from nsa.profile import activate

    from nsa.io.outputs import report_file

    name = args.name or getpass.getuser()
    output = Path(args.output or user_config_dir() / "profiles" / f"{name}.npz").with_suffix(".npz")
    # a re-enrolment replaces the profile (by design), but a bad path fails before the session
    report_file(output, "-o", companions=("{stem}.bank.npz",))
    cfg = LiveConfig.load(args.config)
    if args.from_dir:  # a bad folder or microphone fails in one line before the bank is loaded
        clips, prompts = folder_prompts(args.from_dir)
    else:
        from nsa.live.sources import import_sounddevice, resolve_input_device

        resolve_input_device(import_sounddevice(), args.device)
        prompts = session_prompts(args.takes)
    bank = _live_bank(args.model)
    feed = FileFeed(clips, bank.sr, realtime=args.realtime) if args.from_dir else MicFeed(args.device, bank.sr)
    out = sys.stderr if args.json else sys.stdout
    session = Session(bank, dict(cfg.detect), out=out, ask=None if args.from_dir else terminal_ask(sys.stdin),
                      live_meter=out.isatty())
    try:
        results = session.run(feed, prompts)
    finally:
        if isinstance(feed, MicFeed):
            feed.close()
    if session.quit and not results:
        raise NsaError("enrolment stopped before any take was kept: nothing written")
    enrolment = make_profile(results, bank, output, name=name, base_detect=dict(cfg.detect),
                             adapt=not args.no_adapt)
    profile = enrolment.profile
    summary = {"profile": str(profile.path), "bank": str(profile.bank_path), "name": profile.name,
               "adapted": profile.adapted, "detect": profile.detect, "room": profile.room,
               "report": profile.report, "takes_kept": len(results), "active": None}
    if args.activate:
        summary["active"] = str(activate(profile.path))
    _report(args, summary, *report_lines(profile),
            *([f"active profile: {profile.path} (nsa live and nsa replay use it; --no-profile to not)"]
              if args.activate else [f"use it with --profile {profile.path}, or enroll with --activate"]))
    return 0


DEFAULT_CV_FOLDS = 5


def _cv_folds_problem(folder: str, n_folds: int) -> str | None:
    """Why ``folder``'s labelled clips cannot give ``n_folds`` speaker-disjoint folds (None: they
    can). Read from the file names alone, before any training: one person's own recordings are
    one speaker, and sklearn's fold split failed on them with a traceback after the file was written."""
    from nsa.classify import scan_folder

    clips = scan_folder(folder)
    speakers = sorted({c.speaker for c in clips})
    if len(speakers) < n_folds:
        return (f"{n_folds}-fold speaker-disjoint cross-validation needs clips of {n_folds} or more speakers "
                f"(a file name up to its first '_', or manifest.csv's speaker column); {folder} has "
                f"{len(speakers)} speaker{'s' if len(speakers) != 1 else ''} ({', '.join(speakers[:5])})")
    per_label = {lab: sum(c.label == lab for c in clips) for lab in {c.label for c in clips}}
    if max(per_label.values()) < n_folds:
        return (f"{n_folds}-fold cross-validation needs {n_folds} or more clips of some label; {folder} has "
                + ", ".join(f"{n} {lab}" for lab, n in sorted(per_label.items())))
    return None


def cmd_detect_train(args: argparse.Namespace) -> int:
    from nsa.classify import generated_other, train_from_folder
    from nsa.errors import InputError
    from nsa.research.classifier_cv import LabelledSet, cross_validate, cv_markdown

    from nsa.io.outputs import output_file, report_file

    output = output_file(args.output, default_name="detector.npz", suffixes=(".npz",), force=args.force)
    report_file(args.md, "--md")
    skipped = None
    if args.cv is None:  # the default: skipped, with a warning, where the clips cannot give it
        args.cv = DEFAULT_CV_FOLDS
        skipped = _cv_folds_problem(args.dir, args.cv)
        if skipped is not None:
            log.warning("cross-validation skipped: %s", skipped)
            args.cv = 0
    elif args.cv > 0:
        problem = _cv_folds_problem(args.dir, args.cv)
        if problem is not None:
            raise InputError(f"--cv {args.cv}: {problem}; give fewer folds, or --cv 0 to skip it", path=args.dir)
    clf, clips = train_from_folder(args.dir, other_dirs=args.other or (), n_generated=args.generated_other)
    path = clf.save(output)
    summary: dict[str, Any] = {"classifier": str(path), "n_clips": len(clips),
                               "classes": list(clf.classes_), "n_generated_other": args.generated_other,
                               "temperature": clf.temperature_, "reject_below": clf.reject_below_,
                               "reject_distance": clf.reject_distance_, "components": list(clf.components_)}
    if skipped is not None:
        summary["cv_skipped"] = skipped
    if args.cv:
        log.info("speaker-disjoint %d-fold cross-validation", args.cv)
        bank = None
        if args.bank:
            from nsa.hmm.bank import Bank
            from nsa.hmm.train import default_bank

            bank = default_bank() if args.bank == "default" else Bank.load(args.bank)
        # the same clips as the classifier just trained on: --other folders split into the folds,
        # generated sounds in every training fold
        cv = cross_validate(LabelledSet.load(args.dir, other_dirs=args.other or ()), n_folds=args.cv, bank=bank,
                            generated=generated_other(args.generated_other) if args.generated_other else ())
        summary["cv"] = cv
        if args.md:
            from nsa.io.atomic import write_text

            write_text(args.md, cv_markdown(cv, "nsa " + " ".join(sys.argv[1:])))
    _report(args, summary, f"wrote {path} ({len(clips)} clips, classes {', '.join(clf.classes_)})",
            *([f"speaker-disjoint CV accuracy {summary['cv']['accuracy']:.3f} "
               + " ".join(f"{k}={v:.2f}" for k, v in summary["cv"]["per_class"].items())]
              if args.cv else []))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    import time
    from pathlib import Path

    import sim.gl  # noqa: F401 - the demo renders: the GL backend is chosen before mujoco loads
    from nsa.app.demo import run_demo
    from nsa.motion.plan import Caps
    from robot.config import load_rig
    from sim.errors import RenderError
    from sim.playback import play
    from sim.render import EventLabel, plot_servos, render_video
    from sim.rig import FaceRig

    from nsa.io.outputs import output_folder

    out_dir = output_folder(args.out, reuse=True, writes=DEMO_WRITES, flag="--out")
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    rig = load_rig(args.rig)
    t0 = time.perf_counter()
    profile = None
    if args.profile:  # --profile alone: the active one
        from nsa.errors import InputError
        from nsa.profile import Profile, active_profile

        profile = active_profile() if args.profile == "active" else Profile.load(args.profile)
        if profile is None:
            raise InputError("no active profile: enroll one with `nsa enroll --activate`, or give "
                             "--profile FILE", field="--profile")
        _check_profile_detector(profile)
        print(f"nsa: using {profile.describe()}", file=sys.stderr)
        bank, _ = _bank_and_classifier(args, profile)
    elif args.model:
        bank = _live_bank(args.model)
        from nsa.prep.tracks import preprocessor_kind

        if preprocessor_kind(bank.preprocessor) == "tracks":
            from nsa.errors import InputError

            raise InputError("a tracks model: the demo shows markers; drive the head with `nsa replay CLIP "
                             "--model MODEL` (tracks through config/arkit_map.toml or --retarget)",
                             path=args.model, field="--model")
    else:
        from nsa.app.demo import DEMO_CORPUS
        from nsa.hmm.train import default_bank

        log.info("demo: loading the default bank (first run: builds a %dx%d synthetic corpus "
                 "and trains it, 35 s to 2 min; replay and live reuse it)", *DEMO_CORPUS)
        bank = default_bank(performers=DEMO_CORPUS[0], takes=DEMO_CORPUS[1])
    timings["bank_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    log.info("demo: loading the default retarget (first run: fits it)")
    retarget = _live_retarget(bank, rig)
    timings["retarget_s"] = time.perf_counter() - t0
    gate, clock = build_gate("mock", rig)
    face = FaceRig.from_xml_path(None, rig.path)

    def render(report: Any, path: Path, *, audio: tuple[Any, int],
               events: list[dict[str, Any]]) -> dict[str, Any] | None:
        if args.no_video:
            return None
        labels = [EventLabel.from_event(e, report.sim_time_s) for e in events]
        # the contact sheet: three moments of each event (rising, peak, late)
        times = [e.start_s + f * (e.end_s - e.start_s) for e in labels for f in (0.2, 0.45, 0.7)]
        try:
            return render_video(face, report, path, side_by_side=False, audio=audio, events=labels,
                                title="nsa demo: an unknown voice (P09)", sheet_path=path.with_name("contact_sheet.png"),
                                sheet_times=times or None)
        except RenderError as e:
            log.warning("no video: %s", e)
            return None

    summary = run_demo(args.out, bank, retarget, gate, clock, play=lambda q, fps: play(q, fps, rig=rig, plan=False),
                       render=render, plot_servos=plot_servos, progress=log.info, timings=timings,
                       profile=profile, caps=Caps.from_servos(rig.servos))
    out_dir.commit_new()
    summary["timings_s"]["total_s"] = time.perf_counter() - t_start
    _report(args, summary,
            *(f"{c['action']:7s} -> {c['classified'] or 'not detected':7s} {c['model'] or ''}"
              for c in summary["clips"]),
            f"demo: action accuracy {summary['accuracy']:.2f}; wrote {args.out}/summary.md "
            f"({summary['timings_s']['total_s']:.0f} s)")
    return 0


def cmd_cache(args: argparse.Namespace) -> int:
    """``nsa cache list|prune``: what the cache holds, and removing what this nsa's defaults cannot
    use (``nsa.app.cache``; the default rig's retarget path comes from sim, wired here)."""
    import time
    from dataclasses import replace

    from nsa.app.cache import DEFAULT, UNKNOWN, builds_under_way, default_uses, prune, scan
    from nsa.live.config import LiveConfig
    from nsa.paths import cache_dir

    root = cache_dir()
    try:
        from sim.rig import default_retarget_path

        retarget = default_retarget_path()
    except ImportError:  # no MuJoCo: the retarget fits cannot be named, so none is judged
        retarget = None
    live_cfg = LiveConfig.load(args.config)  # a user's --config may turn a gate on that the shipped one leaves off
    uses = default_uses(args.model or (), retarget, live_cfg.speech_prefix_gate, live_cfg.background_gate)
    entries = scan(root, uses)
    if retarget is None:
        entries = [e if e.kind != "retarget" else replace(e, status=UNKNOWN, why="MuJoCo absent: cannot tell")
                   for e in entries]
    mb = 1e6
    if args.cache_command == "list":
        doc = {"cache": str(root), "entries": [e.record() for e in entries],
               "total_bytes": sum(e.bytes for e in entries),
               "default_bytes": sum(e.bytes for e in entries if e.status == DEFAULT),
               "prunable_bytes": sum(e.bytes for e in entries if e.status not in (DEFAULT, UNKNOWN))}
        _report(args, doc, *(f"{e.status:8s} {e.kind:15s} {e.bytes / mb:8.1f} MB  "
                             f"{time.strftime('%Y-%m-%d %H:%M', time.gmtime(e.last_used))}  {e.name}: {e.what}; {e.why}"
                             for e in entries),
                f"{root}: {len(entries)} entries, {doc['total_bytes'] / mb:.0f} MB; "
                f"`nsa cache prune` would free {doc['prunable_bytes'] / mb:.0f} MB")
        return 0
    busy = builds_under_way(root)
    done = prune(root, entries, dry_run=args.dry_run)
    if busy and not args.dry_run:
        raise NsaError(f"{root}: a build is under way ({busy[0][0]}, pid {busy[0][1]}): nothing removed; "
                       "run `nsa cache prune` when it is done")
    removed = [d for d in done if d.removed]
    freed = sum(d.entry.bytes for d in removed)
    doc = {"cache": str(root), "dry_run": bool(args.dry_run),
           "removed": [{"name": d.entry.name, "kind": d.entry.kind, "bytes": d.entry.bytes} for d in removed],
           "skipped": [{"name": d.entry.name, "kind": d.entry.kind, "reason": d.reason} for d in done if not d.removed],
           "freed_bytes": freed, "kept": len(entries) - len(removed),
           "builds_under_way": [{"name": n, "pid": pid} for n, pid in busy]}
    verb = "would remove" if args.dry_run else "removed"
    _report(args, doc, *(f"{verb} {d.entry.name} ({d.entry.bytes / mb:.1f} MB)" for d in removed),
            *(f"skipped {d.entry.name}: {d.reason}" for d in done if not d.removed),
            f"{root}: {verb} {len(removed)} entries, {freed / mb:.0f} MB; kept {doc['kept']}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    import importlib.util

    from nsa.paths import PROJECT_ROOT

    path = PROJECT_ROOT / "bench" / "run_all.py"
    if not path.is_file():
        raise NsaError(f"{path}: benchmarks not found (they ship with the source checkout)")
    spec = importlib.util.spec_from_file_location("nsa_bench_run_all", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    argv = (["--quick"] if args.quick else []) + (["--only", *args.only] if args.only else []) \
        + (["--json", args.json_file] if args.json_file else [])
    return int(module.main(argv))


# --- parser ---------------------------------------------------------------------------------
class _Formatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default once: not for flags and unset options, nor where the help
    text already says it."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)


def _add(sub: Any, name: str, func: Callable[[argparse.Namespace], int], help: str,
         example: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help, description=f"{help}\n\nexample:\n  {example}",
                       formatter_class=_Formatter)
    p.set_defaults(func=func)
    return p


def _group(sub: Any, name: str, help: str, title: str, example: str,
           dest: str | None = None) -> Any:
    """A command with actions (``nsa corpus make``): its parser, returning its ACTION sub-parsers."""
    g = sub.add_parser(name, help=help, formatter_class=_Formatter,
                       description=f"{title}\n\nexample:\n  {example}")
    return g.add_subparsers(dest=dest or f"{name}_command", metavar="ACTION", required=True)


def _marker_layout_args(p: argparse.ArgumentParser, what: str) -> None:
    """A marker file in the user's own layout, as a data set manifest's mapping and units columns say it."""
    p.add_argument("--mapping", help=f"marker mapping of the {what}: a config/mappings name or a .toml "
                                     "file (default: the file's canonical names, else a shipped mapping "
                                     "that fits; docs/CORPUS.md 'Your marker layout')")
    p.add_argument("--units", choices=("mm", "cm", "m"),
                   help=f"units of the {what}'s coordinates (default: what the file or the mapping says, else mm)")


def _profile_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--profile", help="speaker profile from `nsa enroll` (default: the active one, if any)")
    g.add_argument("--no-profile", action="store_true", help="do not use the active speaker profile")


_RETARGET_HELP = ("retarget file from `nsa retarget fit` (needs no MuJoCo, so a Dynamixel run never "
                  "loads the simulator); without it the rig's default fit (fitted once and cached)")


def _session_args(p: argparse.ArgumentParser) -> None:
    """What `nsa replay` and `nsa live` share: the head, the models, the speaker profile, the view."""
    p.add_argument("--backend", choices=["sim", "dynamixel", "mock"], default="sim")
    p.add_argument("--port", help="serial port of the servo bus (dynamixel; default: the rig file's)")
    p.add_argument("--model", help="bank folder or model file, or 'default-tracks' (the default blendshape "
                                   "bank, built once on first use); without it the cached default bank")
    p.add_argument("--rig", help="rig file; without it config/rig.toml")
    p.add_argument("--retarget", help=_RETARGET_HELP)
    p.add_argument("--tracks-map", help="blendshape -> servo table for a tracks model (default: "
                                        "config/arkit_map.toml; a `nsa retarget fit-tracks` file goes "
                                        "in --retarget)")
    p.add_argument("--detector", help="action classifier from `nsa detect train`; without it the profile's, "
                                      "else the default classifier (trained on a synthetic voice world)")
    _profile_args(p)
    p.add_argument("--view", nargs="?", const="viewer", metavar="FILE.rrd",
                   help="watch in rerun (pip install 'nsa[view]'); with FILE.rrd, record to that file")
    p.add_argument("--json", action="store_true")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="nsa", formatter_class=_Formatter,
                                     description="Voice-driven animatronic face for laughs, cries, "
                                                 "sneezes and yawns.\n\nexamples:\n  nsa demo\n"
                                                 "  nsa replay laugh.wav --backend sim\n"
                                                 "  nsa live --device 0 --backend dynamixel --port /dev/ttyUSB0")
    from nsa import __version__

    parser.add_argument("--version", action="version", version=f"nsa {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    # [corpus parser]
    csub = _group(sub, "corpus", "synthetic performer corpus: make, show", "synthetic performer corpus",
                  "nsa corpus make out/corpus")
    p = _add(csub, "make", cmd_corpus_make, "write the synthetic performer corpus (WAV + C3D + manifest)",
             "nsa corpus make out/corpus --performers 8 --takes 8 --seed 0")
    p.add_argument("out", help="output folder (new or empty; --force to rebuild nsa's files in it)")
    p.add_argument("--force", action="store_true",
                   help="replace nsa's own files in a non-empty OUT (other files are kept)")
    p.add_argument("--performers", type=int, default=8)
    p.add_argument("--takes", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, help="processes (default: up to 4 for 64+ takes, else 1)")
    p.add_argument("--channel", choices=("world", "none"), default="world",
                   help="recording chain per take: world = random room, noise, microphone, rate, "
                        "codec (docs/CORPUS.md); none = the pristine voice")
    p.add_argument("--clean", action="store_true", help="the same as --channel none")
    p.add_argument("--motion", choices=("markers", "tracks"), default="markers",
                   help="the face as 30 markers (C3D) or as ARKit-style blendshape weights "
                        "(tracks CSV, docs/CORPUS.md)")
    p.add_argument("--json", action="store_true")
    p = _add(csub, "show", cmd_corpus_show, "plot a take: spectrogram, first PCA parameters, markers",
             "nsa corpus show out/corpus/P01_laugh_01 -o take.png")
    p.add_argument("take", help="take id in a data set folder, or a take's WAV/C3D path")
    p.add_argument("-o", "--output", required=True, help="PNG file")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.add_argument("--data", help="data set folder (default: the take's folder)")
    p.add_argument("--json", action="store_true")

    # [hmm parser]
    p = _add(sub, "train", cmd_train, "train audio-visual HMMs from a data set",
             "nsa train out/corpus -o out/bank --mode bank --states 10")
    p.add_argument("data", help="data set folder with manifest.csv")
    p.add_argument("--cluster", metavar="ADDRESS", help="run the model fits on the Dask cluster at this scheduler address (tcp://host:8786); needs pip install 'nsa[cluster]'")
    p.add_argument("-o", "--output", required=True, help="model file (.npz) or a folder (the bank goes in FOLDER/bank.npz)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.add_argument("--mode", choices=["person-action", "action", "person", "bank"], default="bank",
                   help="models per person x action, per action, per person; bank = person-action")
    p.add_argument("--states", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p = _add(sub, "adapt", cmd_adapt, "adapt a bank's audio models to your recordings (MAP)",
             "nsa adapt out/bank my_clips/ -o out/my_bank   # my_clips/laugh/*.wav ... or unlabelled")
    p.add_argument("bank", help="bank file or folder, or 'default' (or 'default-tracks': the default blendshape bank)")
    p.add_argument("audio_dir", help="folder of clips: <action>/ sub-folders, or clips directly (unlabelled)")
    p.add_argument("-o", "--output", required=True, help="adapted bank file (.npz) or folder")
    p.add_argument("--relevance", type=float, default=16.0,
                   help="MAP prior weight in frames per state: larger trusts the bank more")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.add_argument("--json", action="store_true")
    p = _add(sub, "synth", cmd_synth, "synthesise marker motion from audio",
             "nsa synth out/bank clip.wav -o motion.c3d")
    p.add_argument("model", help="model file or bank folder, or 'default' (the default bank, as nsa replay "
                                 "takes it without --model) or 'default-tracks' (the default blendshape bank: "
                                 "ARKit weights, built once on first use, then cached)")
    p.add_argument("audio", help="WAV/FLAC/OGG/MP3 file, or TAKE.c3d:CHANNEL (a C3D's analog channel)")
    p.add_argument("-o", "--output", required=True, help="motion file (.c3d, .csv or .tsv; a folder: FOLDER/motion.c3d)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.add_argument("--live-link", action="store_true",
                   help="a blendshape model: write the CSV in Live Link Face's layout (Timecode, "
                        "BlendShapeCount, the 52 ARKit weights), as Unreal's Live Link Face importer reads it")
    p.add_argument("--method", choices=SYNTH_METHODS, default="avhmm+",
                   help="the paper's synthesis or the measured improvement")
    p.add_argument("--model-name", help="use this bank model for the whole clip (no segmentation)")
    p.add_argument("--whole-clip", action="store_true",
                   help="the paper's path: the bank's best model for the whole clip, not one choice per "
                        "event (also taken with --model-name, --method avhmm, or a bank of other labels)")
    p.add_argument("--detector", help="action classifier file (nsa detect train) choosing each event's "
                                      "action (default: the profile's, else the bank's default classifier)")
    p.add_argument("--compensate", choices=COMPENSATIONS,
                   help="opt-in, per event: compensate each event's models for the room (and noise) chosen "
                        "from the clip by likelihood, or ('blind...') estimated from the whole clip's free "
                        "decays and level (nsa.hmm.compensate); off by default")
    _profile_args(p)
    p.add_argument("--json", action="store_true")
    p = _add(sub, "eval", cmd_eval, "reproduce the paper's experiments with baselines",
             "nsa eval out/corpus --protocol paper --json out/eval.json --md out/eval.md")
    p.add_argument("data", nargs="?", help="data set folder (default: the default corpus)")
    p.add_argument("--protocol", choices=["paper", "quick"], default="paper")
    p.add_argument("--json", dest="json_file", help="write results JSON here")
    p.add_argument("--md", dest="md_file", help="write Markdown tables here")
    p.add_argument("--jobs", type=int, default=2, help="parallel processes for training")
    p.add_argument("--cluster", metavar="ADDRESS", help="run the model fits on the Dask cluster at this scheduler address (tcp://host:8786); needs pip install 'nsa[cluster]'")
    p.add_argument("--real-audio", metavar="DIR",
                   help="instead: synthesise every clip of a folder-per-label audio set with a bank")
    p.add_argument("--model", help="with --real-audio: bank folder (default: the default bank)")
    p.add_argument("--select-plus", action="store_true",
                   help="instead: measure the avhmm+ candidates on DATA (a development corpus)")
    p.add_argument("--print-json", dest="json", action="store_true",
                   help="print a JSON summary on stdout")

    # [sim parser]
    rsub = _group(sub, "retarget", "marker -> servo retarget: fit", "marker -> servo retarget",
                  "nsa retarget fit -o out/retarget.npz")
    p = _add(rsub, "fit", cmd_retarget_fit, "fit the marker -> servo map on sampled rig poses",
             "nsa retarget fit --rig config/rig.toml -o out/retarget.npz")
    p.add_argument("--rig", help="rig file (default: config/rig.toml)")
    p.add_argument("-o", "--output", required=True, help="retarget file (.npz; a folder: FOLDER/retarget.npz)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.add_argument("--samples", type=int, default=1500, help="sampled rig poses to fit on")
    p.add_argument("--markers", help="a performer's marker file: aim the warp at their neutral face "
                                     "and down-weight the markers the rig cannot follow")
    _marker_layout_args(p, "--markers file")
    p.add_argument("--md", help="also write the fit report (held-out joint errors, search) as Markdown")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p = _add(rsub, "fit-tracks", cmd_retarget_fit_tracks,
             "fit a tracks -> servo map on paired takes (a tracks data set and the marker data set of "
             "the same takes, its markers retargeted)",
             "nsa retarget fit-tracks out/tracks out/corpus -o out/tracks_retarget.npz")
    p.add_argument("tracks_data", help="tracks data set folder (e.g. nsa corpus make --motion tracks)")
    p.add_argument("markers_data", help="marker data set folder with the same take ids")
    p.add_argument("--rig", help="rig file (default: config/rig.toml)")
    p.add_argument("--retarget", help="marker retarget file (default: fitted and cached)")
    p.add_argument("-o", "--output", required=True, help="tracks retarget file (.npz)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    ssub = _group(sub, "sim", "MuJoCo simulation: play", "MuJoCo simulation",
                  "nsa sim play motion.c3d --render out/play.mp4")
    p = _add(ssub, "play", cmd_sim_play, "play a motion file on the simulated rig",
             "nsa sim play motion.c3d --render out/play.mp4 --json")
    p.add_argument("motion", help="motion file (.c3d, .csv marker file, servo trajectory .csv, or "
                                  "tracks .csv such as `nsa synth` writes with a tracks model)")
    p.add_argument("--rig", help="rig file (default: config/rig.toml)")
    p.add_argument("--retarget", help="retarget file (default: fitted and cached; for tracks: a "
                                      "`nsa retarget fit-tracks` file, default the --tracks-map table)")
    p.add_argument("--tracks-map", help="blendshape -> servo table for a tracks file "
                                        "(default for tracks: config/arkit_map.toml)")
    _marker_layout_args(p, "marker file (and a --neutral file)")
    p.add_argument("--neutral", default="median",
                   help="the performer's neutral face for the warp: 'median' (the take's per-marker "
                        "median; poor for a take that seldom rests, such as a yawn), 'canonical' (the "
                        "canonical head-frame face), or a marker file of the performer at rest")
    p.add_argument("--no-plan", action="store_true",
                   help="send the file's frames to the gate as they are, without planning them within "
                        "the servos' speed and acceleration caps first (shows what the gate clips)")
    p.add_argument("--refine", type=int, default=0, metavar="STEPS",
                   help="polish the retarget with this many least-squares steps through the rig's "
                        "kinematics per frame (offline; 5-25 ms a frame; helps wide-open yawns)")
    p.add_argument("--lead-frames", type=int, default=2,
                   help="command each frame this many frames early to make up for the servos' lag "
                        "(0: as the live path would play it)")
    p.add_argument("--render", help="write an mp4 here (plus _sheet.png and _servos.png beside it)")
    p.add_argument("--json", action="store_true")

    # [robot parser]
    p = _add(sub, "devices", cmd_devices, "list audio inputs and serial ports", "nsa devices")
    p.add_argument("--json", action="store_true")
    vsub = _group(sub, "servo", "the servo bus: scan, ping, calibrate, reboot, simulate", "the servo bus",
                  "nsa servo scan --port /dev/ttyUSB0", dest="action")
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--rig", help="rig file (default: config/rig.toml)")
    common.add_argument("--baud", type=int, help="baud rate (default: from the rig file)")
    common.add_argument("--json", action="store_true")
    bus_args = argparse.ArgumentParser(add_help=False, parents=[common])
    bus_args.add_argument("--port", help="serial port (default: from the rig file)")

    def _servo_cmd(name: str, help: str, example: str, parent: argparse.ArgumentParser) -> argparse.ArgumentParser:
        q = vsub.add_parser(name, help=help, description=f"{help}\n\nexample:\n  {example}",
                            formatter_class=_Formatter, parents=[parent])
        q.set_defaults(func=cmd_servo)
        return q

    _servo_cmd("scan", "broadcast PING: what answers, against the rig (other baud rates when none does)",
               "nsa servo scan --port /dev/ttyUSB0", bus_args)
    q = _servo_cmd("ping", "PING each servo: round trip, hardware error, temperature",
                   "nsa servo ping --port /dev/ttyUSB0 --id 4", bus_args)
    q.add_argument("--id", type=int, action="append", help="servo id (default: the rig's); may repeat")
    q.add_argument("--reboot", action="store_true", help="also reboot them (same as nsa servo reboot)")
    q = _servo_cmd("reboot", "REBOOT servos (Protocol 2.0): clears a hardware error once its cause is found; "
                   "they come back torque off", "nsa servo reboot --port /dev/ttyUSB0 --id 4", bus_args)
    q.add_argument("--id", type=int, action="append", required=True, help="servo id; may repeat")
    q = _servo_cmd("calibrate", "torque off, then record each part's neutral pose and limits",
                   "nsa servo calibrate --port /dev/ttyUSB0", bus_args)
    q.add_argument("--non-interactive", action="store_true",
                   help="record present positions as neutral without prompting")
    q.add_argument("--write-eeprom", action="store_true",
                   help="also write position limits, Return Delay Time and Operating Mode to EEPROM")
    q.add_argument("--output", help="calibration file (default: <rig>.calibration.json beside your rig file; "
                                    "for the shipped config/rig.toml, in ~/.config/nsa/)")
    q = _servo_cmd("simulate", "serve a simulated chain of the rig's servos on a pty (no head needed)",
                   "nsa servo simulate --duration 600", common)
    q.add_argument("--duration", type=float, help="stop after this many seconds")

    # [live parser]
    p = _add(sub, "replay", cmd_replay, "synthesise from a clip and play it on a backend in sync",
             "nsa replay laugh.wav --backend sim --play-audio")
    p.add_argument("audio", help="WAV/FLAC/OGG/MP3 clip (any rate, any channels), or TAKE.c3d:CHANNEL "
                                 "(a C3D's analog channel, e.g. take.c3d:Mic)")
    _session_args(p)
    p.add_argument("--play-audio", action="store_true", help="play the clip in sync (needs PortAudio)")
    p.add_argument("--fast", action="store_true", help="play as fast as possible (sim/mock only, no audio)")
    p.add_argument("--blend", type=int, metavar="N",
                   help="animate each event with up to N near-tied models of its action, weighted by "
                        "their scores (default 3; 1: the single best model)")
    p.add_argument("--compensate", choices=COMPENSATIONS,
                   help="opt-in: compensate each event's models for the room (and noise) chosen from the "
                        "clip by likelihood, or ('blind...') estimated from the whole clip's free decays and "
                        "level (nsa.hmm.compensate; the JSON's events record it); off by default")
    p.add_argument("--out", default="out/replay", help="folder for the servo CSV and marker C3D")
    p.add_argument("--config", help="live settings file, as nsa live takes it: its [detect] segments the clip, its "
                                    "[idle] moves the head between events ([idle] enabled = false: the neutral face); "
                                    "without it config/live.toml")
    p.add_argument("--render", metavar="FILE.mp4", help="also write the played clip as video with its sound "
                                                        "(plus _sheet.png and _servos.png beside it; sim/mock)")
    _stream_args(p, "not with --fast; --play-audio plays the clip in time with it")
    p = _add(sub, "live", cmd_live, "drive the head from a microphone (or a file in real time)",
             "nsa live --device 0 --backend sim --duration 30 --stats out/live.json")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--device", help="audio input by index or name")
    src.add_argument("--input-file", help="feed this clip instead of a microphone")
    p.add_argument("clip", nargs="?", help=argparse.SUPPRESS)  # `nsa live FILE`: said how to give it (cmd_live)
    p.add_argument("--realtime", action="store_true", help="pace --input-file at real time")
    _session_args(p)
    p.add_argument("--lag", type=int, help="fixed-lag synthesis lag in frames")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--stats", help="write latency statistics JSON here")
    p.add_argument("--events", metavar="FILE",
                   help="write each event's onset, choices and offset as they happen, one JSON object per "
                        "line, flushed per line ('-': stdout, not with --json; docs/JSON.md)")
    p.add_argument("--record", help="save the session (audio, servo CSV) into this folder")
    p.add_argument("--config", help="live settings file; without it config/live.toml")
    _stream_args(p, "needs a microphone or --realtime")
    p = _add(sub, "enroll", cmd_enroll, "teach nsa your voice: a guided session that writes a speaker profile",
             "nsa enroll --device 0 --name alex --activate")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--device", help="audio input by index or name (default: the default input)")
    src.add_argument("--from", dest="from_dir", metavar="DIR",
                     help="instead of a microphone: folder-per-label recordings (DIR/laugh/*.wav, "
                          "DIR/room/ for room noise, any other folder is 'other')")
    p.add_argument("-o", "--output", help="profile file (default: <user config>/nsa/profiles/NAME.npz); "
                                          "its bank is written beside it as NAME.bank.npz")
    p.add_argument("--name", help="the speaker's name (default: the login name)")
    p.add_argument("--activate", action="store_true",
                   help="make it the active profile: nsa live and nsa replay then use it by default")
    p.add_argument("--takes", type=int, default=3, help="takes per action with a microphone (3-5 is plenty)")
    p.add_argument("--model", help="the bank to adapt; without it the cached default bank")
    p.add_argument("--no-adapt", action="store_true", help="do not adapt the bank (classifier and room only)")
    p.add_argument("--realtime", action="store_true", help="with --from: play the clips at real time")
    p.add_argument("--config", help="live settings file; without it config/live.toml")
    p.add_argument("--json", action="store_true")
    dsub = _group(sub, "detect", "non-speech event classifier: train", "non-speech event classifier",
                  "nsa detect train ../shared/data/nonverbal -o out/detector.npz")
    p = _add(dsub, "train", cmd_detect_train, "train the action classifier on folder-per-label audio",
             "nsa detect train ../shared/data/nonverbal -o out/detector.npz")
    p.add_argument("dir", help="folder with one sub-folder of clips per label")
    p.add_argument("-o", "--output", required=True, help="classifier file (.npz; a folder: FOLDER/detector.npz)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.add_argument("--cv", type=int, default=None,
                   help=f"speaker-disjoint CV folds (0: skip; default {DEFAULT_CV_FOLDS}, skipped with a warning "
                        "when the clips come from fewer speakers)")
    p.add_argument("--md", help="write the CV table (per-class recall, confusion) here")
    p.add_argument("--bank", help="also score this bank (or 'default') alone and fused, on the same folds")
    p.add_argument("--other", action="append", metavar="DIR",
                   help="a folder of your own non-target sounds (coughs, speech, the TV...): trained as "
                        "'other' (repeatable; sub-folders of DIR that are not an action already are)")
    p.add_argument("--generated-other", type=int, default=0, metavar="N",
                   help="also train 'other' on N generated clips per family of non-target sound "
                        "(cough, breath, snore, babble, music, knock, room; nsa.corpus.other_sounds)")
    p.add_argument("--json", action="store_true")
    p = _add(sub, "demo", cmd_demo, "the main job on embedded defaults (no mic or head needed)",
             "nsa demo --out out/demo")
    p.add_argument("--out", default="out/demo", help="folder for the video, plots and summary")
    p.add_argument("--model", help="bank folder; without it the demo's cached default bank (4x4 corpus)")
    p.add_argument("--rig", help="rig file; without it config/rig.toml")
    p.add_argument("--no-video", action="store_true", help="skip the mp4 (no offscreen GL needed)")
    p.add_argument("--profile", nargs="?", const="active", metavar="FILE",
                   help="use a speaker profile from `nsa enroll` (alone: the active one)")
    p.add_argument("--json", action="store_true")
    csub = _group(sub, "cache", "what nsa's cache holds: list, prune", "nsa's cache (nsa.paths.cache_dir(): "
                  "$NSA_CACHE or ~/.cache/nsa)", "nsa cache list")
    for name, help, example in (
            ("list", "each cached entry: kind, size, last use, whether this nsa's defaults use it", "nsa cache list"),
            ("prune", "remove the entries this nsa's defaults cannot use (older versions, other config); "
                      "never one a build is using", "nsa cache prune --dry-run")):
        p = _add(csub, name, cmd_cache, help, example)
        p.add_argument("--model", action="append", metavar="BANK",
                       help="also keep what replay/live --model BANK would use (repeatable)")
        p.add_argument("--config", help="the live settings file your replay/live take (its [select] gates are "
                                        "judged as defaults); without it config/live.toml")
        if name == "prune":
            p.add_argument("--dry-run", action="store_true", help="only say what would be removed")
        p.add_argument("--json", action="store_true")

    p = _add(sub, "bench", cmd_bench, "run the benchmarks under bench/ and print a table",
             "nsa bench --json out/bench.json")
    p.add_argument("--json", dest="json_file", help="write every benchmark's JSON, combined, here")
    p.add_argument("--quick", action="store_true", help="each benchmark's short run")
    p.add_argument("--only", nargs="+", metavar="NAME", help="only these benchmarks (e.g. live sim)")
    return parser


def _expected_errors() -> tuple[type[Exception], ...]:
    """The error bases of the packages loaded so far: a package never imported raised nothing,
    and importing ``sim`` here would load it (and its dependencies) for every command."""
    bases: list[type[Exception]] = [NsaError]
    for module, name in (("robot.errors", "RobotError"), ("sim.errors", "SimError")):
        if module in sys.modules:
            bases.append(getattr(sys.modules[module], name))
    return tuple(bases)


_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
_received: list[int] = []


def _interrupt(signum: int, frame: Any) -> None:
    _received.append(signum)
    if len(_received) == 1:
        raise KeyboardInterrupt(f"signal {signal.Signals(signum).name}")
    # A second signal while the first one's safe stop runs (Ctrl-C pressed twice, SIGINT then
    # SIGTERM from a supervisor) must not cut it short: raised inside the torque-off transfer it
    # left torque on. Every stop is bounded (bus timeouts, the output process's stop timeout).
    try:
        os.write(2, b"nsa: already stopping safely (torque first); SIGKILL ends it at once\n")
    except OSError:
        pass


def _report_stopped(args: argparse.Namespace) -> None:
    """With ``--json``, the document of a run a signal stopped before it had its own (``_Stages``)."""
    stages = getattr(args, "run_stages", None)
    doc = None if stages is None else stages.stopped_document(_received[0] if _received else signal.SIGINT)
    if doc is None or not getattr(args, "json", False):
        return
    try:
        _report(args, doc)
        sys.stdout.flush()
    except OSError as e:  # stdout closed by its reader: the exit code still says what happened
        _say(f"nsa: error: {e.strerror or e}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    bound_thread_pools()
    from nsa.progress import set_enabled

    set_enabled(not (args.quiet or getattr(args, "json", False)))  # JSON on stdout: a quiet stderr
    level = logging.DEBUG if args.debug else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    logging.captureWarnings(True)
    # `kill` and a closed terminal take the same safe-stop path as Ctrl-C: every backend's
    # context manager and the safety gate's `finally` run, so torque ends in its safe state.
    # A command that handles the interrupt itself (live, replay: a safe stop) still exits
    # 128 + the signal, as a shell reports it.
    _received.clear()
    previous = {signum: signal.signal(signum, _interrupt) for signum in _SIGNALS}
    try:
        code = int(args.func(args) or 0)
    except KeyboardInterrupt:
        _report_stopped(args)
        _say("nsa: interrupted")
        code = 128 + signal.SIGINT
    except UsageError as e:
        _say(f"nsa: error: {e}")
        code = 2
    except _expected_errors() as e:
        if args.debug:
            raise
        _say(f"nsa: error: {e}")
        code = 1
    except OSError as e:  # a file or device the OS refused: one line, not a traceback
        if args.debug:
            raise
        where = f"{e.filename}: " if e.filename else ""
        _say(f"nsa: error: {where}{e.strerror or e}")
        code = 1
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        _drop_broken_stderr()
    return 128 + _received[0] if _received else code


if __name__ == "__main__":
    sys.exit(main())
