"""docs/results/tracks.{md,json}: tracks data sets through the CLI (issue 10 item 1).

The synthetic ARKit-style set (``nsa corpus make --motion tracks``) and ../shared/data/ema (as
tracks, read where it is) each go through ``nsa train``, ``nsa synth -o out.csv``, ``nsa sim play
out.csv`` (the ARKit table drives the simulated head) and ``nsa eval``; the tables are the eval
JSONs' summaries and per-channel RMS, in track units.

    .venv/bin/python tools/tracks_results.py WORKDIR [--performers 4 --takes 4 --protocol paper]

Every step is a subprocess of the installed ``nsa`` command; a step whose output already exists in
WORKDIR is not run again (delete it to redo).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from nsa.io.atomic import write_text
from nsa.io.mocap import read_tracks
from nsa.paths import shared_data_dir
from nsa.research.evaluate import METHODS

NSA = str(Path(sys.executable).with_name("nsa"))


def run(*args: str, out: Path | None = None, flag: str = "--json") -> dict[str, Any]:
    """``nsa ARGS --json`` (``flag``: ``nsa eval`` prints its JSON with ``--print-json``); the JSON is
    kept beside ``out`` so a rerun of the same command reads it instead (a file left by another
    command for the same output, e.g. other --states, is run again, not reused)."""
    command = "nsa " + " ".join(args)
    cache = None if out is None else out.with_name(out.name + ".cli.json")
    if cache is not None and cache.is_file():
        kept = json.loads(cache.read_text())
        if kept.get("command") == command:
            return kept
    t0 = time.perf_counter()
    res = subprocess.run([NSA, "-q", *args, flag], capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"nsa {' '.join(args)} failed ({res.returncode}): {res.stderr.strip()[-800:]}")
    obj = {"command": command, "wall_s": round(time.perf_counter() - t0, 1),
           "result": json.loads(res.stdout)}
    if cache is not None:
        cache.write_text(json.dumps(obj, indent=1))
    return obj


def chain(name: str, data: Path, work: Path, clip: Path, states: int, protocol: str) -> dict[str, Any]:
    bank, out, ev = work / f"{name}_bank", work / f"{name}_synth.csv", work / f"{name}_eval.json"
    train = run("train", str(data), "-o", str(bank), "--states", str(states), out=bank)
    synth = run("synth", str(bank), str(clip), "-o", str(out), out=out)
    back = read_tracks(out)
    play = run("sim", "play", str(out), out=work / f"{name}_play")
    p = play["result"]
    if not ev.is_file():
        run("eval", str(data), "--protocol", protocol, "--json", str(ev),
            "--md", str(ev.with_suffix(".md")), out=ev, flag="--print-json")
    res = json.loads(ev.read_text())
    return {
        "data": str(data), "takes": res["dataset"]["takes"], "performers": res["dataset"]["performers"],
        "channels": res["channels"], "pca_components": res["pca_components"],
        "train": {"command": train["command"], "models": train["result"]["models"], "wall_s": train["wall_s"]},
        "synth": {"command": synth["command"], "clip": str(clip), "frames": synth["result"]["frames"],
                  "written_rows": len(back.values), "same_channels": list(back.names) == res["channels"],
                  "model": synth["result"]["model"], "wall_s": synth["wall_s"]},
        "sim_play": {"command": play["command"], "frames": p["frames"], "driver": p["tracks"]["driver"],
                     "limit_violations": p["limit_violations"], "speed_violations": p["speed_violations"],
                     "gate_clips": p["gate"]["clips_by_kind"],
                     "missing_channels": p["tracks"].get("missing_channels")},
        "eval": {"protocol": protocol, "summary": res["summary"], "per_channel": res["per_channel"],
                 "action_accuracy": res["action_accuracy"], "timing_total_s": res["timing"].get("total_s"),
                 "avhmm+": res["options"]["avhmm+"], "json": str(ev)},
    }


def fitted(work: Path, tracks: Path, markers: Path, clip_csv: Path) -> dict[str, Any]:
    """``nsa retarget fit-tracks`` on the tracks set paired with the marker corpus of the same
    takes, then ``nsa sim play`` of the synthesised tracks through it."""
    out = work / "tracks_retarget.npz"
    fit = run("retarget", "fit-tracks", str(tracks), str(markers), "-o", str(out), out=out)
    play = run("sim", "play", str(clip_csv), "--retarget", str(out), out=work / "fitted_play")
    p = play["result"]
    return {"fit": {"command": fit["command"], **{k: fit["result"][k] for k in
                                                 ("kernel", "smoothing", "validation", "takes", "frames")}},
            "sim_play": {"command": play["command"], "limit_violations": p["limit_violations"],
                         "speed_violations": p["speed_violations"], "gate_clips": p["gate"]["clips_by_kind"]}}


def ema_manifest(work: Path) -> Path:
    ema = shared_data_dir() / "ema"
    if not ema.is_dir():
        raise SystemExit(f"{ema} is absent (../shared/data); see its README")
    folder = work / "ema"
    folder.mkdir(parents=True, exist_ok=True)
    rows = [f"{p}_S01,{p},{p[0]},speech,1,{ema}/{p}_B01_S01_R01_N_audio.wav,"
            f"{ema}/{p}_B01_S01_R01_N_ema_100Hz.csv,tracks,*_x *_y *_z" for p in ("F01", "M01")]
    (folder / "manifest.csv").write_text("take_id,performer,sex,action,take,audio,motion,kind,channels\n"
                                         + "\n".join(rows) + "\n")
    return folder


def _f(x: Any, nd: int = 4) -> str:
    return "–" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{x:.{nd}f}"


def method_table(s: dict[str, dict[str, float]], keys: list[tuple[str, str]]) -> list[str]:
    L = ["| method | " + " | ".join(k for k, _ in keys) + " |", "|---|" + "---|" * len(keys)]
    return L + [f"| {m} | " + " | ".join(_f(s[m].get(k)) for _, k in keys) + " |" for m in METHODS if m in s]


def markdown(obj: dict[str, Any]) -> str:
    syn, ema = obj["synthetic"], obj.get("ema")
    L = ["# Tracks end to end (issue 10 item 1)", "",
         f"Made by `{obj['command']}` on {obj['machine']} ({obj['load']}); {obj['when']}. "
         "Every step is the `nsa` command line; the numbers are its `--json` outputs.", "",
         "## The synthetic ARKit-style set", "",
         f"`nsa corpus make --motion tracks`: {syn['takes']} takes ({len(syn['performers'])} performers x 4 "
         f"actions), {len(syn['channels'])} ARKit blendshapes (0..1) derived from the corpus controls with "
         f"tracker noise σ 0.02 (docs/CORPUS.md). {syn['pca_components']} PCA components.", "",
         f"- train: `{syn['train']['command']}` -> {syn['train']['models']} models ({syn['train']['wall_s']} s wall)",
         f"- synth: `{syn['synth']['command']}` -> {syn['synth']['frames']} frames; the CSV reads back with "
         f"{syn['synth']['written_rows']} rows and the model's channels: {syn['synth']['same_channels']}",
         f"- sim play (config/arkit_map.toml): {syn['sim_play']['frames']} frames, limit violations "
         f"{syn['sim_play']['limit_violations'] or 'none'}, speed violations "
         f"{syn['sim_play']['speed_violations'] or 'none'}, gate clips {syn['sim_play']['gate_clips']}",
         "", f"### `nsa eval --protocol {syn['eval']['protocol']}`: mean RMS per take, weight units (0..1)", ""]
    keys = [("T1", "T1_mean_rms_mm"), ("T2", "T2_mean_rms_mm"), ("T3 best-LL", "T3_best_mean_rms_mm"),
            ("T3 worst-LL", "T3_worst_mean_rms_mm"), ("T1 velocity err (/s)", "T1_mean_vel_err_mm_s")]
    L += method_table(syn["eval"]["summary"], keys)
    mf = syn["eval"]["summary"]["mean_face"]["T1_mean_rms_mm"]
    s = syn["eval"]["summary"]
    L += ["", "Reading it:",
          f"- avhmm+ is best in every table: T1 {_f(s['avhmm+']['T1_mean_rms_mm'])} against kNN "
          f"{_f(s['knn']['T1_mean_rms_mm'])} ({100 * (1 - s['avhmm+']['T1_mean_rms_mm'] / s['knn']['T1_mean_rms_mm']):.0f} % "
          f"lower) and ridge {_f(s['ridge']['T1_mean_rms_mm'])}; T3 best-LL {_f(s['avhmm+']['T3_best_mean_rms_mm'])} "
          f"against ridge {_f(s['ridge']['T3_best_mean_rms_mm'])} and kNN {_f(s['knn']['T3_best_mean_rms_mm'])}.",
          f"- The paper's avhmm and state means lose to the mean face on T1 (as on the issue's real rig-weight "
          f"data): each frame is one training frame of the decoded state, which brings that frame's tracker "
          f"noise and the other take's blinks along (T1 velocity error {_f(s['avhmm']['T1_mean_vel_err_mm_s'], 2)}/s "
          f"against the mean face's {_f(s['mean_face']['T1_mean_vel_err_mm_s'], 2)}/s); avhmm+'s soft average over "
          "candidates averages that out.",
          f"- Ridge per person x action (T1: two training takes a cell, a 7-frame x 13-MFCC window) overfits "
          f"({_f(s['ridge']['T1_mean_rms_mm'])}, above the mean face); per action (T2) it has four times the data "
          f"({_f(s['ridge']['T2_mean_rms_mm'])}).",
          "- Per channel, the eyes (blinks are not in the voice) and the brows carry the largest errors; "
          "avhmm+ and kNN gain most on jawOpen, mouthStretch and browOuterUp, which the laugh bursts, "
          "yawns and sneeze builds drive together with the voice.",
          f"- PCA: {syn['pca_components']} components keep 95 % of the weights' variance (24 channels, "
          "many of them pairs that differ only by tracker noise).",
          ""]
    L += ["Relative to the mean face (T1): " + ", ".join(
        f"{m} {100 * (syn['eval']['summary'][m]['T1_mean_rms_mm'] / mf - 1):+.0f} %" for m in METHODS
        if m != "mean_face") + f". Action accuracy (T1 held-out): {100 * syn['eval']['action_accuracy']:.1f} %.",
          "", "### Per channel (T1, mean RMS, weight units)", ""]
    pc = syn["eval"]["per_channel"]
    L += ["| channel | " + " | ".join(METHODS) + " |", "|---|" + "---|" * len(METHODS)]
    L += [f"| {c} | " + " | ".join(_f(pc[m]["T1"][c]) for m in METHODS) + " |" for c in syn["channels"]]
    mk = obj.get("markers_eval")
    if mk:
        L += ["", "### The same takes as markers", "",
              "The marker corpus of the same seed holds the same voices and faces (the tracks are derived "
              "from the controls its markers were made from). `nsa eval --protocol "
              f"{mk['protocol']}` on it, mm; the last column puts both kinds on one scale (T1, relative to "
              "each kind's mean face):", "",
              "| method | markers T1 (mm) | markers T3 best (mm) | markers T1 vs mean face | tracks T1 vs mean face |",
              "|---|---|---|---|---|"]
        ms, ts = mk["summary"], syn["eval"]["summary"]
        for m in METHODS:
            L.append(f"| {m} | {_f(ms[m]['T1_mean_rms_mm'], 3)} | {_f(ms[m]['T3_best_mean_rms_mm'], 3)} | "
                     f"{100 * (ms[m]['T1_mean_rms_mm'] / ms['mean_face']['T1_mean_rms_mm'] - 1):+.0f} % | "
                     f"{100 * (ts[m]['T1_mean_rms_mm'] / ts['mean_face']['T1_mean_rms_mm'] - 1):+.0f} % |")
        L += ["", "The ordering is the same (avhmm+ < kNN < mean face, and the paper's avhmm no better than the "
              "mean face); the margins are smaller on tracks because (1) their RMS weighs every channel alike, "
              "so blinks, squints and brows, which the voice does not predict, count as much as the jaw, while "
              "the mm error is dominated by the jaw's large motion; (2) the tracker noise (0.02 on 0..1) is "
              "larger against the motion than the markers' 0.3 mm; (3) a tracks model has neither avhmm+'s "
              "detail stream (the chosen frames' full-resolution values) nor GV, both marker-only so far "
              "(docs/ARCHITECTURE.md, Departures)."]
        same = mk["avhmm+"] == syn["eval"]["avhmm+"]
        L += ["", f"avhmm+ options the same in both runs: {same} (`{json.dumps(syn['eval']['avhmm+'], sort_keys=True)}`)."]
    fr = obj.get("fitted")
    if fr:
        v = fr["fit"]["validation"]
        L += ["", "### The fitted tracks retarget", "",
              f"`{fr['fit']['command']}`: {fr['fit']['kernel']} RBF (smoothing {fr['fit']['smoothing']:g}) on "
              f"{fr['fit']['frames']} frames of {fr['fit']['takes']} paired takes (servo angles from the marker "
              f"retarget of the same takes); held-out joint error median {v['median_rad']:.4f} rad, p95 "
              f"{v['p95_rad']:.4f} rad, RMS {v['rms_rad']:.4f} rad.",
              f"`{fr['sim_play']['command']}`: limit violations {fr['sim_play']['limit_violations'] or 'none'}, "
              f"speed violations {fr['sim_play']['speed_violations'] or 'none'}, gate clips "
              f"{fr['sim_play']['gate_clips']} (the table above: none; the fitted map passes the tracks' "
              "frame-to-frame jitter to every servo it learnt to move, and the gate caps it)."]
    if ema:
        L += ["", "## ../shared/data/ema as tracks", "",
              f"Two Haskins EMA sentences (F01, M01; ~2.6 s each), {len(ema['channels'])} channels (8 sensors x "
              "x/y/z, mm; 100 Hz resampled to 60 fps), read where they are through a manifest "
              "(`kind = tracks`, `channels = *_x *_y *_z`).", "",
              f"- train: `{ema['train']['command']}` -> {ema['train']['models']} models",
              f"- synth: {ema['synth']['frames']} frames, CSV round trip with the same channels: "
              f"{ema['synth']['same_channels']}",
              f"- sim play: refused unless a table maps EMA channels (the ARKit table names none of them): "
              f"{ema['sim_play'].get('error', 'played')}",
              "", f"### `nsa eval --protocol {ema['eval']['protocol']}`: mean RMS per take, mm", "",
              "One take per speaker: no held-out take for T1/T2 (empty), so T3 is the only table: "
              "train on one speaker's sentence, test on the other's.", ""]
        L += method_table(ema["eval"]["summary"], [("T3 best-LL", "T3_best_mean_rms_mm"),
                                                   ("T3 velocity err (mm/s)", "T3_best_mean_vel_err_mm_s")])
        L += ["", obj["ema_needs"]]
    return "\n".join(L) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("work", help="working folder (data sets, banks, eval JSONs)")
    ap.add_argument("--performers", type=int, default=4)
    ap.add_argument("--takes", type=int, default=4)
    ap.add_argument("--protocol", default="paper")
    ap.add_argument("--states", type=int, default=10)
    ap.add_argument("--out", default="docs/results/tracks")
    args = ap.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    arkit = work / "arkit"
    if not (arkit / "manifest.csv").is_file():
        run("corpus", "make", str(arkit), "--performers", str(args.performers), "--takes", str(args.takes),
            "--seed", "0", "--motion", "tracks")
    load0 = os.getloadavg()[0]
    syn = chain("arkit", arkit, work, arkit / "audio" / "P01_laugh_04.wav", args.states, args.protocol)
    ema_dir = ema_manifest(work)
    ema = chain_ema(ema_dir, work, args.protocol)
    markers = work / "markers"
    extra: dict[str, Any] = {}
    if (markers / "manifest.csv").is_file():  # the marker corpus of the same seed and size
        extra["fitted"] = fitted(work, arkit, markers, work / "arkit_synth.csv")
        mev = work / "markers_eval.json"
        if not mev.is_file():
            run("eval", str(markers), "--protocol", args.protocol, "--json", str(mev), out=mev, flag="--print-json")
        m = json.loads(mev.read_text())
        extra["markers_eval"] = {"protocol": args.protocol, "summary": m["summary"],
                                 "avhmm+": m["options"]["avhmm+"], "json": str(mev)}
    obj = {"command": "python tools/tracks_results.py " + " ".join(argv or sys.argv[1:]),
           "machine": f"{os.cpu_count()}-core shared machine", "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "load": f"1-min load average {load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end",
           "synthetic": syn, "ema": ema, **extra,
           "ema_needs": ("To make ema meaningful: tens of sentences per speaker (the Haskins IEEE rate-comparison "
                         "set has hundreds per speaker), so that T1 holds out takes of a speaker the model knows "
                         "and the 10-state HMMs see more than ~160 frames; the same sensors across speakers "
                         "(here they are, at different positions: identity normalisation shifts the means only); "
                         "and a speech action set (phones or syllables), since one 'speech' action per speaker "
                         "leaves the bank nothing to select between.")}
    out = Path(args.out)
    write_text(out.with_suffix(".json"), json.dumps(obj, indent=1, sort_keys=True))
    write_text(out.with_suffix(".md"), markdown(obj))
    print(f"wrote {out.with_suffix('.md')} and .json")
    return 0


def chain_ema(data: Path, work: Path, protocol: str) -> dict[str, Any]:
    """The ema chain; sim play with the ARKit table must refuse EMA channels (they are no blendshapes)."""
    clip = shared_data_dir() / "ema" / "M01_B01_S01_R01_N_audio.wav"
    bank, out, ev = work / "ema_bank", work / "ema_synth.csv", work / "ema_eval.json"
    train = run("train", str(data), "-o", str(bank), "--states", "4", out=bank)
    synth = run("synth", str(bank), str(clip), "-o", str(out), out=out)
    back = read_tracks(out)
    res = subprocess.run([NSA, "sim", "play", str(out)], capture_output=True, text=True)
    play = {"rc": res.returncode, "error": res.stderr.strip().splitlines()[-1] if res.returncode else None}
    if not ev.is_file():
        run("eval", str(data), "--protocol", protocol, "--json", str(ev), "--md", str(ev.with_suffix(".md")), out=ev, flag="--print-json")
    r = json.loads(ev.read_text())
    return {"data": str(data), "takes": r["dataset"]["takes"], "performers": r["dataset"]["performers"],
            "channels": r["channels"], "pca_components": r["pca_components"],
            "train": {"command": train["command"], "models": train["result"]["models"]},
            "synth": {"command": synth["command"], "frames": synth["result"]["frames"],
                      "written_rows": len(back.values), "same_channels": list(back.names) == r["channels"]},
            "sim_play": play,
            "eval": {"protocol": protocol, "summary": r["summary"], "per_channel": r["per_channel"],
                     "json": str(ev)}}


if __name__ == "__main__":
    raise SystemExit(main())
