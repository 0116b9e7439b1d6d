"""The nsa command line: the one place that wires nsa, robot and sim together.

Each command is a thin handler ``cmd_<name>(args) -> int`` that imports its implementation
lazily (hardware, simulator and audio-device libraries are only loaded by the commands that
use them). Errors raised on purpose print as one line and exit 2; ``--debug`` shows tracebacks.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable, Sequence
from typing import Any

from nsa.errors import NsaError

log = logging.getLogger("nsa")


def _print_json(obj: Any) -> None:
    json.dump(obj, sys.stdout, indent=2, sort_keys=True, default=_json_default)
    sys.stdout.write("\n")


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


# --- commands -------------------------------------------------------------------------------
# Each section below belongs to one area; keep handlers thin and put the work in the package.

# [corpus] ------------------------------------------------------------------------------------
def cmd_corpus_make(args: argparse.Namespace) -> int:
    import time

    from nsa.corpus import make_corpus
    from nsa.dataset import Dataset

    t0 = time.perf_counter()
    out = make_corpus(args.out, performers=args.performers, takes=args.takes, seed=args.seed,
                      workers=args.workers)
    ds = Dataset.load(out)
    summary = {"out": str(out), "takes": len(ds), "performers": ds.performers, "actions": ds.actions,
               "seconds": round(time.perf_counter() - t0, 2)}
    if args.json:
        _print_json(summary)
    else:
        print(f"wrote {len(ds)} takes ({len(ds.performers)} performers x {len(ds.actions)} actions) "
              f"to {out} in {summary['seconds']} s")
    return 0


def cmd_corpus_show(args: argparse.Namespace) -> int:
    from nsa.plots import corpus_show

    summary = corpus_show(args.take, args.output, args.data)
    if args.json:
        _print_json(summary)
    else:
        print(f"wrote {summary['output']}")
    return 0


# [hmm] ---------------------------------------------------------------------------------------
def cmd_train(args: argparse.Namespace) -> int:
    raise NotImplementedError("train")


def cmd_synth(args: argparse.Namespace) -> int:
    raise NotImplementedError("synth")


def cmd_eval(args: argparse.Namespace) -> int:
    raise NotImplementedError("eval")


# [sim] ---------------------------------------------------------------------------------------
def cmd_retarget_fit(args: argparse.Namespace) -> int:
    from nsa.errors import InputError
    from nsa.retarget import estimate_neutral
    from sim.playback import load_motion
    from sim.rig import FaceRig, fit_retarget

    rig = FaceRig.from_xml_path(None, args.rig)
    frames = neutral = None
    if args.markers:
        frames, _, kind = load_motion(args.markers, rig.config)
        if kind != "markers":
            raise InputError("expected a marker file, got a servo trajectory", path=args.markers, field="--markers")
        neutral = estimate_neutral(frames)
    ret = fit_retarget(rig, n_samples=args.samples, seed=args.seed, source_neutral=neutral, source_frames=frames)
    path = ret.save(args.output)
    summary = {k: v for k, v in ret.summary().items() if k != "selection"} | {"path": str(path)}
    if args.json:
        _print_json(summary)
    else:
        v = summary["validation"]
        print(f"retarget: {path} ({summary['kernel']}, smoothing {summary['smoothing']:g}, "
              f"{summary['pca_dims']} PCA dims, {summary['n_samples']} poses)")
        print(f"held-out joint error: median {v['median_rad']:.4f} rad, p95 {v['p95_rad']:.4f} rad")
        print(f"markers the rig cannot move: {', '.join(summary['markers_rig_cannot_move']) or 'none'}")
        if frames is not None:
            print(f"markers not followed: {', '.join(summary['markers_not_followed']) or 'none'}")
    return 0


def cmd_sim_play(args: argparse.Namespace) -> int:
    from pathlib import Path

    from nsa.retarget import Retarget, estimate_neutral
    from nsa.prep.headframe import CANONICAL_FACE
    from sim.playback import load_motion, play
    from sim.rig import FaceRig

    rig = FaceRig.from_xml_path(None, args.rig)
    motion, fps, kind = load_motion(args.motion, rig.config)
    neutral = None
    if kind == "markers":
        neutral = CANONICAL_FACE if args.neutral == "canonical" else estimate_neutral(motion)
    report = play(motion, fps, rig=rig.config, retarget=Retarget.load(args.retarget) if args.retarget else None,
                  source_neutral=neutral)
    summary = report.to_json() | {"motion": str(args.motion)}
    if args.render:
        from sim.render import plot_servos, render_video

        out = Path(args.render)
        summary["render"] = render_video(rig, report, out, sheet_path=out.with_name(out.stem + "_sheet.png"))
        summary["render"]["servo_plot"] = str(plot_servos(report, out.with_name(out.stem + "_servos.png")))
    if args.json:
        _print_json(summary)
    else:
        tr, me = summary["tracking_mm"], summary["marker_error_mm"]
        print(f"played {summary['frames']} frames at {summary['fps']:g} fps, "
              f"{summary['real_time_factor']:.1f}x real time")
        print(f"tracking (achieved vs target pose): rms {tr['rms']:.2f} mm, p95 {tr['p95']:.2f} mm")
        if me:
            print("marker error (achieved vs input, rig space) rms mm: "
                  + ", ".join(f"{g} {v:.2f}" for g, v in me["rms_by_group"].items()))
        print(f"limit violations: {summary['limit_violations'] or 'none'}; "
              f"speed violations: {summary['speed_violations'] or 'none'}; "
              f"gate clips: {summary['gate']['clips_by_kind']}")
        if args.render:
            print(f"video: {summary['render']['path']}")
    return 0


# [robot] -------------------------------------------------------------------------------------
def cmd_devices(args: argparse.Namespace) -> int:
    from robot.devices import format_devices, list_devices

    info = list_devices()
    if args.json:
        _print_json(info)
    else:
        print(format_devices(info))
    return 0


def cmd_servo(args: argparse.Namespace) -> int:
    from robot import servo_tools
    from robot.config import load_rig

    rig = load_rig(args.rig)
    if args.action == "scan":
        res = servo_tools.scan(rig, args.port, args.baud)
    elif args.action == "ping":
        res = servo_tools.ping(rig, args.port, args.baud, args.id, reboot=args.reboot)
    elif args.action == "calibrate":
        res = servo_tools.calibrate(rig, args.port, args.baud, non_interactive=args.non_interactive,
                                    write_eeprom=args.write_eeprom, output=args.output)
    else:
        res = servo_tools.simulate(rig, args.baud, args.duration,
                                   announce=lambda s: print(s, file=sys.stderr if args.json else sys.stdout,
                                                            flush=True))
    if args.json:
        _print_json(res)
    else:
        print(servo_tools.format_result(args.action, res))
    return 0 if res["ok"] else 1


# [live] --------------------------------------------------------------------------------------
def cmd_replay(args: argparse.Namespace) -> int:
    raise NotImplementedError("replay")


def cmd_live(args: argparse.Namespace) -> int:
    raise NotImplementedError("live")


def cmd_detect_train(args: argparse.Namespace) -> int:
    from nsa import detect

    clf, clips = detect.train_from_folder(args.dir)
    path = clf.save(args.output)
    summary: dict[str, Any] = {"classifier": str(path), "n_clips": len(clips),
                               "classes": list(clf.classes_)}
    if args.cv:
        log.info("speaker-disjoint %d-fold cross-validation", args.cv)
        bank = None
        if args.bank:
            from nsa.hmm.bank import Bank, default_bank

            bank = default_bank() if args.bank == "default" else Bank.load(args.bank)
        cv = detect.cross_validate(args.dir, n_folds=args.cv, bank=bank)
        summary["cv"] = cv
        if args.md:
            from nsa.io.atomic import write_text

            write_text(args.md, detect.cv_markdown(cv, "nsa " + " ".join(sys.argv[1:])))
    if args.json:
        _print_json(summary)
    else:
        print(f"wrote {path} ({len(clips)} clips, classes {', '.join(clf.classes_)})")
        if args.cv:
            print(f"speaker-disjoint CV accuracy {summary['cv']['accuracy']:.3f} "
                  + " ".join(f"{k}={v:.2f}" for k, v in summary["cv"]["per_class"].items()))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    raise NotImplementedError("demo")


def cmd_bench(args: argparse.Namespace) -> int:
    raise NotImplementedError("bench")


# --- parser ---------------------------------------------------------------------------------
class _Formatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    pass


def _add(sub: Any, name: str, func: Callable[[argparse.Namespace], int], help: str,
         example: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help, description=f"{help}\n\nexample:\n  {example}",
                       formatter_class=_Formatter)
    p.set_defaults(func=func)
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="nsa", formatter_class=_Formatter,
                                     description="Voice-driven animatronic face for laughs, cries, "
                                                 "sneezes and yawns.")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logging")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    # [corpus parser]
    corpus = sub.add_parser("corpus", help="synthetic performer corpus: make, show")
    csub = corpus.add_subparsers(dest="corpus_command", metavar="ACTION", required=True)
    p = _add(csub, "make", cmd_corpus_make, "write the synthetic performer corpus (WAV + C3D + manifest)",
             "nsa corpus make out/corpus --performers 8 --takes 8 --seed 0")
    p.add_argument("out", help="output folder")
    p.add_argument("--performers", type=int, default=8)
    p.add_argument("--takes", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, help="processes (default: up to 4 for 16+ takes)")
    p.add_argument("--json", action="store_true")
    p = _add(csub, "show", cmd_corpus_show, "plot a take: spectrogram, first PCA parameters, markers",
             "nsa corpus show out/corpus/P01_laugh_01 -o take.png")
    p.add_argument("take", help="take id in a data set folder, or a take's WAV/C3D path")
    p.add_argument("-o", "--output", required=True, help="PNG file")
    p.add_argument("--data", help="data set folder (default: the take's folder)")
    p.add_argument("--json", action="store_true")

    # [hmm parser]
    p = _add(sub, "train", cmd_train, "train audio-visual HMMs from a data set",
             "nsa train out/corpus -o out/bank --mode bank --states 10")
    p.add_argument("data", help="data set folder with manifest.csv")
    p.add_argument("-o", "--output", required=True, help="model file or bank folder")
    p.add_argument("--mode", choices=["person-action", "action", "bank"], default="bank")
    p.add_argument("--states", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p = _add(sub, "synth", cmd_synth, "synthesise marker motion from audio",
             "nsa synth out/bank clip.wav -o motion.c3d")
    p.add_argument("model", help="model file or bank folder")
    p.add_argument("audio", help="WAV/FLAC/OGG file")
    p.add_argument("-o", "--output", required=True, help="motion file (.c3d or .csv)")
    p.add_argument("--json", action="store_true")
    p = _add(sub, "eval", cmd_eval, "reproduce the paper's experiments with baselines",
             "nsa eval out/corpus --protocol paper --json out/eval.json --md out/eval.md")
    p.add_argument("data", nargs="?", help="data set folder (default: the default corpus)")
    p.add_argument("--protocol", choices=["paper", "quick"], default="paper")
    p.add_argument("--json", dest="json_file", help="write results JSON here")
    p.add_argument("--md", dest="md_file", help="write Markdown tables here")

    # [sim parser]
    retarget = sub.add_parser("retarget", help="marker -> servo retarget: fit")
    rsub = retarget.add_subparsers(dest="retarget_command", metavar="ACTION", required=True)
    p = _add(rsub, "fit", cmd_retarget_fit, "fit the marker -> servo map on sampled rig poses",
             "nsa retarget fit --rig config/rig.toml -o out/retarget.npz")
    p.add_argument("--rig", help="rig file (default: config/rig.toml)")
    p.add_argument("-o", "--output", required=True, help="retarget file (.npz, with a .json beside it)")
    p.add_argument("--samples", type=int, default=1500, help="sampled rig poses to fit on")
    p.add_argument("--markers", help="a performer's marker file: aim the warp at their neutral face "
                                     "and down-weight the markers the rig cannot follow")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    simp = sub.add_parser("sim", help="MuJoCo simulation: play")
    ssub = simp.add_subparsers(dest="sim_command", metavar="ACTION", required=True)
    p = _add(ssub, "play", cmd_sim_play, "play a motion file on the simulated rig",
             "nsa sim play motion.c3d --render out/play.mp4 --json")
    p.add_argument("motion", help="motion file (.c3d, .csv marker file, or servo trajectory .csv)")
    p.add_argument("--rig", help="rig file (default: config/rig.toml)")
    p.add_argument("--retarget", help="retarget file (default: fitted and cached)")
    p.add_argument("--neutral", choices=["median", "canonical"], default="median",
                   help="the performer's neutral face for the warp: the take's per-marker median, "
                        "or the canonical head-frame face")
    p.add_argument("--render", help="write an mp4 here (plus _sheet.png and _servos.png beside it)")
    p.add_argument("--json", action="store_true")

    # [robot parser]
    p = _add(sub, "devices", cmd_devices, "list audio inputs and serial ports", "nsa devices")
    p.add_argument("--json", action="store_true")
    p = _add(sub, "servo", cmd_servo, "scan, ping or calibrate the servo bus (simulate: serve a simulated "
             "chain of the rig's servos on a pty)",
             "nsa servo scan --port /dev/ttyUSB0")
    p.add_argument("action", choices=["scan", "ping", "calibrate", "simulate"])
    p.add_argument("--port", help="serial port (default: from the rig file)")
    p.add_argument("--baud", type=int, help="baud rate (default: from the rig file)")
    p.add_argument("--rig", help="rig file (default: config/rig.toml)")
    p.add_argument("--id", type=int, action="append", help="servo id (ping); may repeat")
    p.add_argument("--reboot", action="store_true", help="ping: reboot the servos (clears hardware errors)")
    p.add_argument("--non-interactive", action="store_true",
                   help="calibrate: record present positions as neutral without prompting")
    p.add_argument("--write-eeprom", action="store_true",
                   help="calibrate: also write position limits, Return Delay Time and Operating Mode to EEPROM")
    p.add_argument("--output", help="calibrate: calibration file (default: <rig>.calibration.json beside it)")
    p.add_argument("--duration", type=float, help="simulate: stop after this many seconds")
    p.add_argument("--json", action="store_true")

    # [live parser]
    p = _add(sub, "replay", cmd_replay, "synthesise from a clip and play it on a backend in sync",
             "nsa replay laugh.wav --backend sim --play-audio")
    p.add_argument("audio")
    p.add_argument("--backend", choices=["sim", "dynamixel", "mock"], default="sim")
    p.add_argument("--port")
    p.add_argument("--model", help="model file or bank folder (default: the cached default bank)")
    p.add_argument("--rig")
    p.add_argument("--play-audio", action="store_true")
    p.add_argument("--out", default="out/replay", help="folder for the servo CSV and marker C3D")
    p.add_argument("--json", action="store_true")
    p = _add(sub, "live", cmd_live, "drive the head from a microphone (or a file in real time)",
             "nsa live --device 0 --backend sim --duration 30 --stats out/live.json")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--device", help="audio input by index or name")
    src.add_argument("--input-file", help="feed this clip instead of a microphone")
    p.add_argument("--realtime", action="store_true", help="pace --input-file at real time")
    p.add_argument("--backend", choices=["sim", "dynamixel", "mock"], default="sim")
    p.add_argument("--port")
    p.add_argument("--model")
    p.add_argument("--rig")
    p.add_argument("--lag", type=int, help="fixed-lag synthesis lag in frames")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--stats", help="write latency statistics JSON here")
    p.add_argument("--record", help="save the session (audio, servo CSV) into this folder")
    p.add_argument("--json", action="store_true")
    detect = sub.add_parser("detect", help="non-speech event classifier: train")
    dsub = detect.add_subparsers(dest="detect_command", metavar="ACTION", required=True)
    p = _add(dsub, "train", cmd_detect_train, "train the action classifier on folder-per-label audio",
             "nsa detect train ../shared/data/nonverbal -o out/detector.npz")
    p.add_argument("dir", help="folder with one sub-folder of clips per label")
    p.add_argument("-o", "--output", required=True, help="classifier file (.npz + .json beside it)")
    p.add_argument("--cv", type=int, default=5, help="speaker-disjoint CV folds (0: skip)")
    p.add_argument("--md", help="write the CV table (per-class recall, confusion) here")
    p.add_argument("--bank", help="also score this bank (or 'default') alone and fused, on the same folds")
    p.add_argument("--json", action="store_true")
    p = _add(sub, "demo", cmd_demo, "the main job on embedded defaults (no mic or head needed)",
             "nsa demo --out out/demo")
    p.add_argument("--out", default="out/demo")
    p.add_argument("--json", action="store_true")
    p = _add(sub, "bench", cmd_bench, "run the benchmarks under bench/ and print a table",
             "nsa bench --json out/bench.json")
    p.add_argument("--json", dest="json_file")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.DEBUG if args.debug else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    logging.captureWarnings(True)
    from robot.errors import RobotError
    from sim.errors import SimError

    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("nsa: interrupted", file=sys.stderr)
        return 130
    except (NsaError, RobotError, SimError) as e:
        if args.debug:
            raise
        print(f"nsa: error: {e}", file=sys.stderr)
        return 2
    except (FileNotFoundError, PermissionError, IsADirectoryError) as e:
        if args.debug:
            raise
        print(f"nsa: error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
