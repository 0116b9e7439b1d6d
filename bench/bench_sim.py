"""Benchmark of the sim area: retarget fit time, per-frame retarget cost (target <= 0.5 ms),
simulation real-time factor (bare backend and through the safety gate), render frames per second.

    python bench/bench_sim.py [--quick] [--json FILE]

Timings are wall-clock on whatever machine runs it; compare rows of one run as ratios.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _report import report  # noqa: E402

import sim.gl  # noqa: E402,F401 - picks the GL backend before mujoco loads
from sim.backend import SimBackend  # noqa: E402
from sim.playback import play  # noqa: E402
from nsa.io.jsonable import json_default  # noqa: E402
from sim.rig import FaceRig, fit_retarget  # noqa: E402

SEED = 0


def _per_frame_ms(fn: Any, frames: np.ndarray, repeats: int) -> float:
    for x in frames[:5]:
        fn(x)
    t0 = time.perf_counter()
    for _ in range(repeats):
        for x in frames:
            fn(x)
    return (time.perf_counter() - t0) * 1e3 / (repeats * len(frames))


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="small sizes, a few seconds")
    ap.add_argument("--json", help="also write the JSON here (default: out/bench/bench_sim.json)")
    args = ap.parse_args(argv)
    quick = args.quick
    rng = np.random.default_rng(SEED)
    print(f"[seed] bench_sim: {SEED}")
    rig = FaceRig.from_xml_path()
    rows: list[dict[str, Any]] = []

    n_samples = 400 if quick else 1500
    grid = dict(kernels=("cubic",), smoothings=(100.0,), neighbors=(None,), variances=(0.9999,)) if quick else {}
    t0 = time.perf_counter()
    ret = fit_retarget(rig, n_samples=n_samples, seed=SEED, **grid)
    fit_s = time.perf_counter() - t0
    rows.append({"what": "retarget fit", "variant": f"{n_samples} poses, {len(ret.selection_)} grid points",
                 "value": fit_s, "unit": "s"})

    q = rig.sample_poses(50 if quick else 200, rng)
    rig_frames = rig.fk(q)
    reps = 2 if quick else 5
    # The cost does not depend on where the markers are: the same frames go through both paths.
    one_src = _per_frame_ms(lambda x: ret.markers_to_servos(x), rig_frames, reps)
    one_rig = _per_frame_ms(lambda x: ret.markers_to_servos(x, space="rig"), rig_frames, reps)
    t0 = time.perf_counter()
    ret.markers_to_servos(rig_frames)
    batch = (time.perf_counter() - t0) * 1e3 / len(rig_frames)
    rows += [{"what": "retarget per frame", "variant": "one frame, with warp (live path)", "value": one_src,
              "unit": "ms", "target": 0.5},
             {"what": "retarget per frame", "variant": "one frame, rig space (no warp)", "value": one_rig,
              "unit": "ms"},
             {"what": "retarget per frame", "variant": "batch of frames, with warp", "value": batch, "unit": "ms"}]

    seconds = 2.0 if quick else 10.0
    n = int(seconds * rig.config.frame_rate)
    keys = rig.sample_poses(int(seconds) + 1, rng)
    traj = np.stack([np.interp(np.linspace(0, len(keys) - 1, n), np.arange(len(keys)), keys[:, j])
                     for j in range(keys.shape[1])], axis=1)
    with SimBackend() as b:
        b.enable_torque()
        t0 = time.perf_counter()
        for row in traj:
            b.write_targets(dict(zip(b.servo_names, row)))
        bare = seconds / (time.perf_counter() - t0)
    rep = play(traj, rig.config.frame_rate)
    rows += [{"what": "simulation real-time factor", "variant": "SimBackend alone", "value": bare, "unit": "x"},
             {"what": "simulation real-time factor", "variant": "play() through SafetyGate", "value":
              rep.real_time_factor, "unit": "x"}]

    try:
        from sim.render import FaceRenderer

        n_render = 20 if quick else 120
        with FaceRenderer(rig, 480, 384) as fr:
            fr.render(rep.qpos[0])
            t0 = time.perf_counter()
            for t in range(n_render):
                fr.render(rep.qpos[t % rep.n_frames])
            fps_rig = n_render / (time.perf_counter() - t0)
            t0 = time.perf_counter()
            for t in range(n_render):
                k = t % rep.n_frames
                fr.render(rep.qpos[k])
                fr.render(rep.qpos[k], markers_only=True, markers=[(rep.target_sites[k], np.ones(4, np.float32))])
            fps_side = n_render / (time.perf_counter() - t0)
        rows += [{"what": "render", "variant": "480x384 rig only", "value": fps_rig, "unit": "frames/s"},
                 {"what": "render", "variant": "480x384 rig + markers panel", "value": fps_side, "unit": "frames/s"}]
    except sim.errors.RenderError as e:
        rows.append({"what": "render", "variant": f"skipped: {e}", "value": float("nan"), "unit": ""})

    extra = {"quick": quick, "seed": SEED, "note": "wall-clock; machine shared with other work unless stated"}
    obj = report("bench_sim", rows, extra)
    if args.json:
        import json

        from nsa.io.atomic import write_text

        write_text(args.json, json.dumps(obj, indent=2, default=json_default))
    return obj


if __name__ == "__main__":
    main()
