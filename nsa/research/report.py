"""Markdown and JSON renderings of ``nsa.research.evaluate.evaluate`` results, shaped like the paper's tables."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from nsa import __version__
from nsa.io.atomic import write_text
from nsa.io.jsonable import finite


def _f(x: float | None, nd: int = 2) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


def _cell(c: dict[str, float] | None, nd: int = 2) -> str:
    return "–" if not c else f"{c['mean']:.{nd}f} ({c['min']:.{nd}f}–{c['max']:.{nd}f})"


def _grid(cells: dict[str, dict[str, dict]], rows: list[str], cols: list[str], corner: str,
          nd: int = 2) -> list[str]:
    out = [f"| {corner} | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for r in rows:
        out.append(f"| {r} | " + " | ".join(_cell(cells.get(c, {}).get(r), nd) for c in cols) + " |")
    return out


def _per_channel(per: dict[str, Any], channels: list[str]) -> list[str]:
    """Tracks: each channel's mean RMS per method (T1, else T3 best-LL), track units."""
    table = "T1" if any("T1" in v for v in per.values()) else "T3_best"
    methods = [m for m in per if table in per[m]]
    L = [f"## Per channel ({table.replace('_', ' ')}, mean RMS, track units)", "",
         "| channel | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    L += [f"| {c} | " + " | ".join(_f(per[m][table][c], 4) for m in methods) + " |" for c in channels]
    return L + [""]


def to_markdown(res: dict[str, Any], command: str | None = None) -> str:
    ds, proto, tabs = res["dataset"], res["protocol"], res["tables"]
    actions, people = ds["actions"], ds["performers"]
    L = [f"# Evaluation — `{proto['name']}` protocol", ""]
    if command:
        L += [f"Made by: `{command}`", ""]
    L += [f"Data: `{ds['folder']}` — {ds['takes']} takes, {len(people)} performers, "
          f"{ds['frames']} frames at {ds['fps']:g} fps; {res['pca_components']} PCA components. "
          f"Seed {res['seed']}. " + (
              f"Tracks: {len(res['channels'])} channels; errors are RMS per take in the channels' own "
              "units (root of the mean over frames and channels of the squared difference; the "
              "`*_mm` keys keep their names), shown as mean (min–max) over the takes of a cell; "
              "lower is better." if res.get("kind") == "tracks" else
              "Errors are RMS in mm per take (root of the mean squared 3-D marker "
              "distance), shown as mean (min–max) over the takes of a cell; lower is better."), ""]
    L += ["## Summary", "",
          "| method | T1 mean | T2 mean | T3 best-LL | T3 worst-LL | T1 velocity err "
          f"({'units/s' if res.get('kind') == 'tracks' else 'mm/s'}) |",
          "|---|---|---|---|---|---|"]
    nd = 4 if res.get("kind") == "tracks" else 2  # weights in 0..1 need more digits than mm
    for m, s in res["summary"].items():
        L.append(f"| {m} | {_f(s.get('T1_mean_rms_mm'), nd)} | {_f(s.get('T2_mean_rms_mm'), nd)} | "
                 f"{_f(s.get('T3_best_mean_rms_mm'), nd)} | {_f(s.get('T3_worst_mean_rms_mm'), nd)} | "
                 f"{_f(s.get('T1_mean_vel_err_mm_s'), nd - 1)} |")
    L += ["", "Baselines do not select a model, so their T3 best and worst are the same number. "
          f"avhmm+ options: `{json.dumps(res['options']['avhmm+'], sort_keys=True)}`.", ""]
    if res.get("per_channel"):
        L += _per_channel(res["per_channel"], res["channels"])
    by_method = res.get("t3_best_beats_worst_fraction_by_method",
                        {"avhmm": res["t3_best_beats_worst_fraction"]})
    L += ["- T3: best-LL model beats worst-LL in "
          + ", ".join(f"{_f(100 * f, 0)} % ({m})" for m, f in by_method.items())
          + " of (person, action) cells (avhmm+'s best is its top-n combination, its worst the "
          "single worst-LL model; avhmm's and state_means' are single models both ways).",
          f"- Action classification by the bank: {_f(100 * res['action_accuracy'], 1)} % on T1's "
          f"held-out takes (known voices), {_f(100 * res['action_accuracy_unknown_voice'], 1)} % "
          "on T3's (unknown voices).", ""]
    for m in ("avhmm", "avhmm+"):
        if m in tabs.get("T1", {}):
            L += [f"## T1 — person- and action-specific models, K = {proto['k_t1']} ({m})", ""]
            L += _grid(tabs["T1"][m], people, actions, "performer", nd) + [""]
    if "T2" in tabs:
        L += [f"## T2 — one model per action over all performers, K = {proto['k_t2']}", ""]
        L += ["| method | " + " | ".join(actions) + " |", "|---" * (len(actions) + 1) + "|"]
        for m, cells in tabs["T2"].items():
            L.append(f"| {m} | " + " | ".join(_cell(cells.get(a, {}).get("all"), nd) for a in actions)
                     + " |")
        L.append("")
    if "T3" in tabs:
        L += [f"## T3 — unknown voices (leave one performer out, K = {proto['k_t3']})", "",
              "Per action: best-LL / worst-LL mean RMS of the paper's method for each held-out "
              "performer.", "",
              "| performer | " + " | ".join(actions) + " |", "|---" * (len(actions) + 1) + "|"]
        cells = {(c["person"], c["action"]): c for c in res["t3_cells"]}
        for p in sorted({c["person"] for c in res["t3_cells"]}):
            L.append(f"| {p} | " + " | ".join(
                f"{_f(cells[(p, a)]['best_rms_mm'], nd)} / {_f(cells[(p, a)]['worst_rms_mm'], nd)}"
                if (p, a) in cells else "–" for a in actions) + " |")
        L += ["", "| method | " + " | ".join(actions) + " |", "|---" * (len(actions) + 1) + "|"]
        for key, c in tabs["T3"].items():
            if key.endswith("@best") or key.split("@")[0] in ("avhmm", "state_means"):
                L.append(f"| {key} | " + " | ".join(_cell(c.get(a, {}).get("all"), nd)
                                                    for a in actions) + " |")
        L += ["", "Sex analysis (how often the best / worst model was trained on a same-sex "
              "performer):", "", "| input voice | n | best same-sex | worst same-sex |",
              "|---|---|---|---|"]
        for s, v in res["sex_analysis"].items():
            L.append(f"| {s} | {v['n']} | {_f(100 * v['best_same_sex'], 0)} % | "
                     f"{_f(100 * v['worst_same_sex'], 0)} % |")
        L.append("")
    if res.get("k_sweep"):
        L += ["## K sweep (T1 split, paper's method)", "", "| K | mean RMS (mm) | seconds |",
              "|---|---|---|"]
        L += [f"| {r['K']} | {_f(r['mean_rms_mm'])} | {_f(r['seconds'], 1)} |" for r in res["k_sweep"]]
        L.append("")
    t = res.get("timing", {})
    L += ["## Timing (shared 2-core machine: pessimistic)", "",
          "| stage | seconds |", "|---|---|"] + [f"| {k} | {_f(v, 1)} |" for k, v in t.items()]
    return "\n".join(L) + "\n"


def write_results(res: dict[str, Any], json_path: str | Path | None = None,
                  md_path: str | Path | None = None, command: str | None = None) -> None:
    """Write the JSON (all per-take rows included) and/or the Markdown tables, atomically."""
    if json_path:
        write_text(json_path, json.dumps(finite({**res, "command": command, "nsa_version": __version__}), indent=1, sort_keys=True,
                                         default=float, allow_nan=False))
    if md_path:
        write_text(md_path, to_markdown(res, command))


def write_real_audio(res: dict[str, Any], json_path: str | Path | None = None,
                     md_path: str | Path | None = None, command: str | None = None) -> None:
    """The real-audio check (``nsa.research.evaluate.evaluate_real_audio``) as JSON and Markdown."""
    if json_path:
        # Per-clip rows stay out: they name the recordings, which must not travel with the project.
        summary = {k: v for k, v in res.items() if k != "rows"}
        write_text(json_path, json.dumps({**summary, "command": command, "nsa_version": __version__}, indent=1, default=float))
    if not md_path:
        return
    labels = sorted(res["confusion"])
    guesses = sorted({g for row in res["confusion"].values() for g in row})
    L = ["# Synthesis from real non-speech audio", ""]
    if command:
        L += [f"Made by: `{command}`", ""]
    L += [f"Clips: {res['clips']} from `{res['folder']}`; bank: {res.get('bank', '?')}.", "",
          f"- every output finite: **{res['all_finite']}**",
          f"- every output inside the range of the bank's training PCA parameters: "
          f"**{res['all_in_range']}**",
          f"- action accuracy over the {res['scored_clips']} clips whose label the bank knows: "
          f"**{_f(100 * res['action_accuracy'], 1)} %** (chance {_f(100 * res['chance'], 0)} %; "
          f"always answering the commonest label: {_f(100 * res['majority_share'], 1)} %)",
          f"- frames far outside every selected model's training audio (no state's Gaussian would "
          f"produce them once in a million): **{_f(100 * res['mean_far_fraction'], 1)} %** on "
          "average", "",
          "Confusion (rows: the clip's label; columns: the bank's guess):", "",
          "| label | " + " | ".join(guesses) + " |", "|---" * (len(guesses) + 1) + "|"]
    for lab in labels:
        L.append(f"| {lab} | " + " | ".join(str(res["confusion"][lab].get(g, 0)) for g in guesses)
                 + " |")
    L += ["", "Why the bank fails here, and what fixes it: the bank has heard only synthetic 48 kHz "
          "voices, and these are 16 kHz phone recordings of real people, so nearly every frame lies "
          "outside every model's training audio and the likelihoods rank models by how far off they "
          "are, not by action. What fixes it: (1) decide the action with the audio-only classifier "
          "`nsa detect train` fits on real labelled clips (speaker-disjoint CV 0.78 on this set, "
          "`docs/results/detect_nonverbal_cv.md`; the live path and replay already do, with the bank's "
          "weight 0); (2) band-limit the features to what both sources share (`[features] highfreq = "
          "8000`) with per-clip cepstral mean normalisation; (3) above all, train the bank on audio + "
          "motion captures of real voices, which is what the bank exists for."]
    write_text(md_path, "\n".join(L) + "\n")


def write_select_plus(rows: list[dict[str, Any]], data: str, json_path: str | Path | None = None,
                      md_path: str | Path | None = None, command: str | None = None) -> None:
    """The avhmm+ selection table (``nsa.research.evaluate.select_plus``) as JSON and Markdown."""
    if json_path:
        write_text(json_path, json.dumps({"data": str(data), "rows": rows, "command": command, "nsa_version": __version__},
                                         indent=1, default=float))
    if not md_path:
        return
    L = ["# Choosing avhmm+ on a development corpus", ""]
    if command:
        L += [f"Made by: `{command}`", ""]
    L += [f"Data: `{data}` (a corpus other than the evaluation one). T1: person x action models, "
          "K = 10, half of the takes held out; T3: leave one performer out, the best-likelihood "
          "model (or the mean of the top-3 models' outputs) of the other performers. Mean RMS in "
          "mm per take; lower is better.", "", "| variant | T1 | T3 | options |", "|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r.get("T1_mean_rms_mm", float("inf")),
                                         r.get("T3_mean_rms_mm", float("inf")))):
        opts = "" if not r.get("options") else "`" + json.dumps(
            {k: v for k, v in r["options"].items() if v not in (None, 0, 0.0, "state")} or
            {"paper": True}, sort_keys=True) + "`"
        L.append(f"| {r['variant']} | {_f(r.get('T1_mean_rms_mm'), 3)} | "
                 f"{_f(r.get('T3_mean_rms_mm'), 3)} | {opts} |")
    write_text(md_path, "\n".join(L) + "\n")
