"""The full chain on corpus takes: captured markers -> align -> retarget -> simulated rig.

For each take it reports, per marker group, the RMS distance in rig space (mm) between the
performer's warped markers and (a) the rig's achieved sites after playback through the safety
gate, (b) the retarget's static answer (FK of its servo angles, no dynamics), and (c) a rig left
at neutral (the baseline to beat). With ``--down-weight`` a second retarget per performer is
fitted with that performer's *other* takes as ``source_frames`` (held out from the take played).

    python tools/sim_chain.py --corpus out/corpus --md docs/results/sim_chain.md --json out/sim_chain.json
    python tools/sim_chain.py --files ../shared/data/mocap/*.csv --md docs/results/sim_realdata.md

A docs generator, not part of the product: it lives in tools/ (not shipped, nothing imports it
but its test), so ``sim`` holds only the simulator and ``nsa.research`` never imports ``sim``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nsa.io.atomic import write_text
from nsa.markers import MARKER_GROUPS, RIGID_MARKERS, indices
from nsa.retarget import Retarget
from sim.playback import FACE_GROUPS, LEAD_FRAMES, load_motion, play
from sim.rig import FaceRig, default_retarget, fit_retarget

MAX_IRLS_FRAMES = 600


def corpus_neutral(corpus: str | Path, performer: str) -> np.ndarray:
    """A corpus performer's true neutral face (the generator's), aligned as ``load_motion`` aligns takes."""
    from nsa.corpus.face import FaceModel
    from nsa.corpus.performer import sample_performer
    from nsa.prep.align import align_to_reference
    from nsa.prep.headframe import CANONICAL_FACE

    seed = json.loads((Path(corpus) / "corpus.json").read_text())["params"]["seed"]
    truth = FaceModel(sample_performer(int(performer.lstrip("P")) - 1, seed)).neutral
    rigid = indices(RIGID_MARKERS)
    return align_to_reference(truth[None], CANONICAL_FACE[rigid], rigid, scale="none")[0][0]


def _group_rms(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    e = np.linalg.norm(a - b, axis=2)
    return {g: float(np.sqrt((e[:, indices(MARKER_GROUPS[g])] ** 2).mean())) for g in FACE_GROUPS}


def run_chain(corpus: str | Path, *, down_weight: bool = False, retarget: Retarget | None = None,
              rig: FaceRig | None = None) -> dict[str, Any]:
    from nsa.dataset import Dataset

    rig = rig or FaceRig.from_xml_path()
    base = retarget or default_retarget(rig.config.path)
    ds = Dataset.load(corpus)
    takes = {rec.take_id: (rec, *load_motion(Path(corpus) / rec.motion, rig.config)[:2]) for rec in ds.takes}
    rows, reports = [], {}
    fixed = dict(kernels=(base.kernel_,), smoothings=(base.smoothing_,), neighbors=(base.neighbors_,),
                 variances=(base.variance_kept_,))
    for perf in ds.performers:
        neutral = corpus_neutral(corpus, perf)
        variants = {"plain": base.with_source(neutral)}
        mine = [t for t, (rec, _, _) in takes.items() if rec.performer == perf]
        for take_id in mine:
            rec, markers, fps = takes[take_id]
            if down_weight:
                others = np.concatenate([takes[t][1] for t in mine if t != take_id])
                step = max(1, len(others) // MAX_IRLS_FRAMES)
                t0 = time.perf_counter()
                variants["down_weighted"] = fit_retarget(rig, seed=0, source_neutral=neutral,
                                                         source_frames=others[::step], **fixed)
                fit_s = time.perf_counter() - t0
            for name, ret in variants.items():
                rep = play(markers, fps, retarget=ret)
                live = play(markers, fps, retarget=ret, lead_frames=0, plan=False)  # no future: as live
                target = rep.input_sites
                static = rig.fk(ret.markers_to_servos(target, space="rig"))
                hold = np.broadcast_to(rig.neutral_sites(), target.shape)
                row = {"take": take_id, "performer": perf, "action": rec.action, "retarget": name,
                       "frames": rep.n_frames, "real_time_factor": rep.real_time_factor,
                       "played": _group_rms(rep.achieved_sites, target),
                       "played_no_lead": _group_rms(live.achieved_sites, target), "static": _group_rms(static, target),
                       "neutral_hold": _group_rms(hold, target), "gate_clips": rep.gate_stats["clips_by_kind"],
                       "limit_violations": sum(rep.limit_violations().values()),
                       "speed_violations": sum(rep.speed_violations().values())}
                if name == "down_weighted":
                    row["fit_s"] = fit_s
                    reports[take_id] = ret.marker_report()
                rows.append(row)
    return {"corpus": str(corpus), "rows": rows, "marker_reports": reports}


def run_files(paths: Sequence[str | Path], *, rig: FaceRig | None = None,
              retarget: Retarget | None = None) -> list[dict[str, Any]]:
    """The chain on marker files with no known neutral face (the per-marker median stands in)."""
    from nsa.retarget import estimate_neutral

    rig = rig or FaceRig.from_xml_path()
    base = retarget or default_retarget(rig.config.path)
    rows = []
    for path in paths:
        markers, fps, kind, _ = load_motion(path, rig.config)
        ret = base.with_source(estimate_neutral(markers))
        rep = play(markers, fps, retarget=ret)
        target = rep.input_sites
        rows.append({"file": Path(path).name, "frames": rep.n_frames, "played": _group_rms(rep.achieved_sites, target),
                     "static": _group_rms(rig.fk(ret.markers_to_servos(target, space="rig")), target),
                     "neutral_hold": _group_rms(np.broadcast_to(rig.neutral_sites(), target.shape), target),
                     "limit_violations": sum(rep.limit_violations().values()),
                     "speed_violations": sum(rep.speed_violations().values()),
                     "real_time_factor": rep.real_time_factor})
    return rows


def files_markdown(rows: list[dict[str, Any]], command: str) -> str:
    lines = ["# The chain on real motion capture (AnimFace, 41 markers mapped to the canonical 30)", "",
             f"Made by `{command}` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
             "RMS distance (mm, rig space) between the warped performer markers and the rig, per group: "
             "played (through the safety gate) / static (retarget only) / rig held at neutral. The "
             "performer's neutral face is unknown here, so the take's per-marker median stands in; these "
             "are single-region exercises (one file moves the jaw, another the brows, ...).", "",
             "| file | frames | " + " | ".join(FACE_GROUPS) + " | limit / speed violations |",
             "|---|---|" + "---|" * len(FACE_GROUPS) + "---|"]
    for r in rows:
        cells = [f"{r['played'][g]:.2f} / {r['static'][g]:.2f} / {r['neutral_hold'][g]:.2f}" for g in FACE_GROUPS]
        lines.append(f"| {r['file']} | {r['frames']} | " + " | ".join(cells)
                     + f" | {r['limit_violations']} / {r['speed_violations']} |")
    return "\n".join(lines + [""])


def to_markdown(result: dict[str, Any], command: str) -> str:
    rows = result["rows"]
    variants = sorted({r["retarget"] for r in rows}, key=["plain", "down_weighted"].index)
    lines = ["# The full chain on corpus takes: captured markers -> retarget -> simulated rig", "",
             f"Made by `{command}` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
             "RMS distance (mm, rig space) between the performer's warped markers and the rig, per marker "
             "group, averaged over takes. *played*: the frames planned within the servos' speed and "
             "acceleration caps from the rest pose (as `nsa replay` and `nsa sim play` do), then the "
             "achieved sites after playback through the safety gate (servo dynamics, the same caps), each "
             f"frame commanded {LEAD_FRAMES} frames early to make up for the servos' lag (offline "
             "playback's default); *live*: the frames as they come, unplanned and commanded on time, as "
             "the live path must; *static*: the retarget's answer without dynamics; "
             "*neutral hold*: the rig left at neutral (baseline). The performer's neutral face is the corpus "
             "generator's (ground truth), aligned like the takes. `LID_LO_*` cannot move on this rig (no "
             "lower-lid servos), so *lids* keeps a floor.", ""]
    for v in variants:
        lines += [f"## retarget: {v}", "", "| action | takes | " + " | ".join(
            f"{g} played / live / static / hold" for g in FACE_GROUPS) + " | limit / speed violations |",
                  "|---|---|" + "---|" * len(FACE_GROUPS) + "---|"]
        for action in sorted({r["action"] for r in rows}):
            sel = [r for r in rows if r["retarget"] == v and r["action"] == action]
            cells = []
            for g in FACE_GROUPS:
                p, lv, s, h = (np.mean([r[k][g] for r in sel])
                               for k in ("played", "played_no_lead", "static", "neutral_hold"))
                cells.append(f"{p:.2f} / {lv:.2f} / {s:.2f} / {h:.2f}")
            viol = f"{sum(r['limit_violations'] for r in sel)} / {sum(r['speed_violations'] for r in sel)}"
            lines.append(f"| {action} | {len(sel)} | " + " | ".join(cells) + f" | {viol} |")
        rtf = np.median([r["real_time_factor"] for r in rows if r["retarget"] == v])
        lines += ["", f"Median simulation real-time factor {rtf:.1f}x (shared 2-core machine).", ""]
    if result["marker_reports"]:
        reps = list(result["marker_reports"].values())
        names = [m["marker"] for m in reps[0]]
        lines += ["## Markers the rig follows (down-weighted fits, over all takes)", "",
                  "| marker | mean weight | mean residual mm | followed in |", "|---|---|---|---|"]
        for i, n in enumerate(names):
            w = np.mean([r[i]["weight"] for r in reps])
            res = [r[i]["residual_mm"] for r in reps if r[i]["residual_mm"] is not None]
            fol = sum(bool(r[i]["follows"]) for r in reps)
            lines.append(f"| {n} | {w:.2f} | {np.mean(res):.2f} | {fol}/{len(reps)} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--corpus", help="corpus folder (default: make one with --performers/--takes)")
    ap.add_argument("--performers", type=int, default=4)
    ap.add_argument("--takes", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--down-weight", action="store_true")
    ap.add_argument("--files", nargs="+", help="marker files to play instead of a corpus (median neutral)")
    ap.add_argument("--md", help="write the Markdown table here")
    ap.add_argument("--json", help="write the rows here")
    args = ap.parse_args(argv)
    command = "python tools/sim_chain.py " + " ".join(argv if argv is not None else __import__("sys").argv[1:])
    if args.files:
        rows = run_files(args.files)
        md = files_markdown(rows, command)
        print(md)
        if args.md:
            write_text(args.md, md)
        return {"rows": rows}
    corpus = args.corpus
    if corpus is None:
        from nsa.corpus import default_corpus
        corpus = default_corpus(performers=args.performers, takes=args.takes, seed=args.seed)
    result = run_chain(corpus, down_weight=args.down_weight)
    md = to_markdown(result, command)
    print(md)
    if args.md:
        write_text(args.md, md)
    if args.json:
        write_text(args.json, json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
