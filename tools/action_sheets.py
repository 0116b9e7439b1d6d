"""Contact sheets of the four actions on the simulated rig, for docs/results/.

For each action, the demo's clip by the unseen voice (P09, in neither bank) goes through what
``nsa replay`` does offline (the bank chooses action and model, avhmm+ synthesis, the default
retarget), the servo trajectory is played on the MuJoCo rig through the safety gate, and frames
evenly spaced over the sound are tiled, each labelled with its time, the action and confidence,
and the jaw opening. A Markdown summary gives, per action, how far the parts that carry it moved.

    .venv/bin/python tools/action_sheets.py --out docs/results
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import sim.gl  # noqa: F401  isort: skip - renders: the GL backend is chosen before mujoco loads

import numpy as np

from nsa.app.demo import DEMO_CORPUS, DEMO_PERFORMER, demo_clips
from nsa.hmm.train import default_bank
from nsa.io.atomic import write_text
from nsa.live.pipeline import bank_neutral_face
from nsa.live.replay import synthesize_clip
from nsa.io.jsonable import json_default
from sim.playback import play
from sim.render import contact_sheet, iter_frames
from sim.rig import FaceRig, default_retarget

FRAMES = 8
# servo ranges a reader checks an action by (rad): (servo, what it shows)
CUES = {"laugh": [("jaw", "jaw open"), ("corner_l_raise", "corners up"), ("cheek_l", "cheeks up"),
                  ("neck_pitch", "head pitch")],
        "cry": [("corner_l_raise", "corners down (negative)"), ("brow_inner_l", "inner brows up"),
                ("lid_l", "lids closing")],
        "sneeze": [("lid_l", "lids shut"), ("neck_pitch", "head pitch (forward jerk: positive)"), ("jaw", "jaw")],
        "yawn": [("jaw", "jaw open"), ("lid_l", "lids closing"), ("brow_outer_l", "brows")]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="docs/results")
    args = ap.parse_args()
    out = Path(args.out)
    t_start = time.perf_counter()
    bank = default_bank(performers=DEMO_CORPUS[0], takes=DEMO_CORPUS[1])
    rig = FaceRig.from_xml_path()
    retarget = default_retarget(rig.config.path, source_neutral=bank_neutral_face(bank))
    names = rig.servo_names
    rows = []
    for action, audio in demo_clips(bank.sr, int(bank.fps)):
        markers, info = synthesize_clip(bank, audio)
        q = retarget.markers_to_servos(markers)
        report = play(q, float(bank.fps), rig=rig.config)
        ach = report.achieved_q
        # frames evenly spaced over where the motion is (first to last frame away from neutral)
        moving = np.flatnonzero(np.abs(ach - rig.neutral).max(axis=1) > 0.03)
        lo, hi = (moving[0], moving[-1]) if len(moving) else (0, report.n_frames - 1)
        index = np.linspace(lo, hi, FRAMES).round().astype(int)
        label = f"{info['action']} {info['confidence']:.2f}"
        jaw = names.index("jaw")
        frames, labels = [], []
        for k, f in zip(index, iter_frames(rig, report, side_by_side=False, index=index)):
            frames.append(f)
            labels.append(f"{k / report.fps:.2f} s  {label}  jaw {ach[k, jaw]:.2f} rad")
        sheet = contact_sheet(frames, out / f"sheet_{action}.png", labels=labels,
                              title=f"{action}: clip by an unseen voice (P{DEMO_PERFORMER + 1:02d}) -> "
                                    f"{label}, model {info['model']}")
        cues = {s: {"what": w, "min": float(ach[:, names.index(s)].min()), "max": float(ach[:, names.index(s)].max()),
                    "range": [float(v) for v in rig.limits[names.index(s)]]} for s, w in CUES[action]}
        rows.append({"action": action, "classified": info["action"], "confidence": info["confidence"],
                     "model": info["model"], "seconds": report.sim_time_s, "sheet": sheet.name, "cues": cues})
    write_text(out / "action_sheets.json", json.dumps(rows, indent=1, default=json_default))
    lines = ["# The four actions on the simulated rig (contact sheets)", "",
             f"Made by `.venv/bin/python tools/action_sheets.py --out {args.out}` on "
             f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} ({time.perf_counter() - t_start:.0f} s on the "
             "shared 2-core machine, software GL). Each clip is the demo's take of that action by performer "
             f"P{DEMO_PERFORMER + 1:02d} (in neither bank); the demo bank ({DEMO_CORPUS[0]}x{DEMO_CORPUS[1]} corpus) "
             "chooses the action and model from the audio alone, avhmm+ synthesises markers, the default "
             "retarget maps them to servos and the MuJoCo rig plays them through the safety gate. "
             f"{FRAMES} frames evenly spaced over the motion; labels: time, classified action and confidence, "
             "jaw angle. The table gives the range each servo that carries the action actually reached "
             "(achieved, after the gate and the servo dynamics), against its travel.", "",
             "| action | classified (conf.) | model | servo: achieved min .. max (range) |", "|---|---|---|---|"]
    for r in rows:
        cues = "; ".join(f"{s} ({c['what']}): {c['min']:.2f} .. {c['max']:.2f} ({c['range'][0]:g} .. {c['range'][1]:g})"
                         for s, c in r["cues"].items())
        lines.append(f"| [{r['action']}]({r['sheet']}) | {r['classified']} ({r['confidence']:.2f}) | {r['model']} "
                     f"| {cues} |")
    lines += [""] + [f"![{r['action']}]({r['sheet']})" for r in rows] + [""]
    write_text(out / "action_sheets.md", "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
