"""Benchmark of the sim area: retarget fit time, per-frame retarget cost (target <= 0.5 ms),
simulation real-time factor (bare backend and through the safety gate), and the render cost per
frame of the video users see (640x512: the rig alone, with the markers panel, and the whole
mp4 path with overlay, encoding and sound) under each software GL backend (EGL and OSMesa; each
in its own process, since MuJoCo fixes its GL backend when it loads).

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


_RENDER_CODE = """
import json, sys, time
import numpy as np
import sim.gl
from sim.playback import play
from sim.render import VIDEO_SIZE, FaceRenderer, render_video
from sim.rig import FaceRig
n = int(sys.argv[1]); out = sys.argv[2]
rig = FaceRig.from_xml_path()
rng = np.random.default_rng(0)
keys = rig.sample_poses(4, rng, move_neck=True)
traj = np.stack([np.interp(np.linspace(0, 3, 2 * n), np.arange(4), keys[:, j]) for j in range(keys.shape[1])], 1)
rep = play(traj, 60.0)
res = {}
with FaceRenderer(rig, *VIDEO_SIZE) as fr:
    fr.render(rep.qpos[0])
    t0 = time.perf_counter()
    for k in range(n):
        fr.render(rep.qpos[k])
    res["rig"] = (time.perf_counter() - t0) * 1e3 / n
    t0 = time.perf_counter()
    for k in range(n):
        fr.render(rep.qpos[k]); fr.render(rep.qpos[k], markers_only=True, markers=[(rep.target_sites[k], np.ones(4, np.float32))])
    res["side"] = (time.perf_counter() - t0) * 1e3 / n
audio = np.zeros(int(rep.sim_time_s * 48000), np.float32)
v = render_video(rig, rep, out, side_by_side=False, audio=(audio, 48000))
res["video"] = 1e3 / v["render_fps"]
print("RESULT", json.dumps(res))
"""


def _render_rows(backend: str, quick: bool) -> list[dict[str, Any]]:
    """Render cost per frame at 640x512 under ``MUJOCO_GL=backend``, measured in a fresh process."""
    import os
    import subprocess
    import tempfile

    n = 15 if quick else 60
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
        proc = subprocess.run([sys.executable, "-c", _RENDER_CODE, str(n), str(Path(tmp) / "v.mp4")], env=env,
                              capture_output=True, text=True, timeout=1200)
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if line is None:
        why = (proc.stderr.strip().splitlines() or ["no output"])[-1][:200]
        return [{"what": f"render ({backend})", "variant": f"skipped: {why}", "value": float("nan"), "unit": ""}]
    import json

    res = json.loads(line[len("RESULT "):])
    return [{"what": f"render ({backend})", "variant": "640x512 rig only", "value": res["rig"], "unit": "ms/frame"},
            {"what": f"render ({backend})", "variant": "640x512 rig + markers panel (sim play --render)",
             "value": res["side"], "unit": "ms/frame"},
            {"what": f"render ({backend})", "variant": "640x512 mp4 at 30 fps: render + overlay + H.264/AAC (demo)",
             "value": res["video"], "unit": "ms/frame"}]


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

    for backend in ("egl", "osmesa"):
        rows += _render_rows(backend, quick)

    extra = {"quick": quick, "seed": SEED, "note": "wall-clock; machine shared with other work unless stated"}
    obj = report("bench_sim", rows, extra)
    if args.json:
        import json

        from nsa.io.atomic import write_text

        write_text(args.json, json.dumps(obj, indent=2, default=json_default))
    return obj


if __name__ == "__main__":
    main()
