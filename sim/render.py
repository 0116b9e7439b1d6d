"""Offscreen pictures of the rig: frames, an mp4, a PNG contact sheet, target-vs-achieved plots.

The GL backend is chosen by ``sim.gl`` (imported here first) before MuJoCo loads (``MUJOCO_GL``:
EGL, else OSMesa); when no backend can make a context, every entry point raises RenderError
saying what to install. Markers arrive in mm of the head frame and are drawn as spheres moved
with the skull.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from sim import gl  # isort: skip - chooses the GL backend before mujoco loads

import mujoco
import numpy as np

from nsa.io.atomic import atomic_path
from sim.errors import RenderError
from sim.playback import PlaybackReport
from sim.rig import FaceRig, mj_from_head

MARKER_RADIUS_M = 0.0025
ACHIEVED_RGBA = np.array([0.1, 0.9, 0.3, 1.0], dtype=np.float32)
INPUT_RGBA = np.array([1.0, 0.3, 0.1, 1.0], dtype=np.float32)
VISUAL_GROUP = 2


class FaceRenderer:
    """A mujoco.Renderer on the rig's ``face`` camera. Use as a context manager (frees the GL context)."""

    def __init__(self, rig: FaceRig, width: int = 480, height: int = 384, camera: str = "face"):
        if mujoco.mj_name2id(rig.model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            names = [rig.model.camera(i).name for i in range(rig.model.ncam)]
            raise RenderError(f"no camera {camera!r} in {rig.model_path}; cameras are {', '.join(names)}")
        self.rig, self.camera = rig, camera
        self.data = mujoco.MjData(rig.model)
        if gl.GL_PROBLEM:
            raise RenderError(f"no offscreen OpenGL backend: {gl.GL_PROBLEM}; {gl.GL_INSTALL_HINT}")
        try:
            self._renderer = mujoco.Renderer(rig.model, height=height, width=width)
        except Exception as e:  # ImportError, mujoco.FatalError, ctypes/GL errors: all "no GL here"
            backend = os.environ.get("MUJOCO_GL", "")
            raise RenderError(f"no offscreen OpenGL backend works (MUJOCO_GL={backend!r}: "
                              f"{type(e).__name__}: {e}); {gl.GL_INSTALL_HINT}") from e
        self._rig_opt = mujoco.MjvOption()
        self._rig_opt.sitegroup[:] = 0
        self._markers_opt = mujoco.MjvOption()
        self._markers_opt.geomgroup[VISUAL_GROUP] = 0
        self._markers_opt.sitegroup[:] = 0

    def render(self, qpos: np.ndarray, *, markers: Sequence[tuple[np.ndarray, np.ndarray]] = (),
               markers_only: bool = False) -> np.ndarray:
        """One (H, W, 3) uint8 frame at ``qpos``; ``markers``: (points (30, 3) mm head frame, rgba) sets."""
        d = self.data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(self.rig.model, d)
        mujoco.mj_camlight(self.rig.model, d)  # cameras and lights are placed here, not by kinematics
        r = self._renderer
        r.update_scene(d, camera=self.camera, scene_option=self._markers_opt if markers_only else self._rig_opt)
        scn = r.scene
        for points, rgba in markers:
            for p in mj_from_head(points, d, self.rig.head_id):
                if scn.ngeom >= scn.maxgeom:
                    break
                mujoco.mjv_initGeom(scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                                    np.array([MARKER_RADIUS_M, 0, 0]), p, np.eye(3).ravel(), rgba)
                scn.ngeom += 1
        return r.render().copy()

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> "FaceRenderer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def iter_frames(rig: FaceRig, report: PlaybackReport, *, width: int = 480, height: int = 384,
                camera: str = "face", side_by_side: bool = True, stride: int = 1) -> Iterator[np.ndarray]:
    """Frames of a playback: the rig, and beside it (``side_by_side``) the achieved marker sites
    (green) against the input markers (orange; the target pose's sites when servos were played)."""
    reference = report.input_sites if report.input_sites is not None else report.target_sites
    with FaceRenderer(rig, width, height, camera) as fr:
        for t in range(0, report.n_frames, stride):
            left = fr.render(report.qpos[t])
            if not side_by_side:
                yield left
                continue
            right = fr.render(report.qpos[t], markers_only=True,
                              markers=[(reference[t], INPUT_RGBA), (report.achieved_sites[t], ACHIEVED_RGBA)])
            yield np.concatenate([left, right], axis=1)


def render_video(rig: FaceRig, report: PlaybackReport, path: str | Path, *, width: int = 480,
                 height: int = 384, camera: str = "face", side_by_side: bool = True,
                 sheet_path: str | Path | None = None, sheet_frames: int = 12) -> dict[str, Any]:
    """Write the playback as an H.264 mp4 at its frame rate (and a PNG contact sheet), atomically.

    Returns {path, frames, render_fps, sheet}; ``render_fps`` is frames rendered per wall second.
    """
    import time

    import imageio.v2 as imageio

    path = Path(path)
    if width % 16 or height % 16:
        raise RenderError(f"video size must be a multiple of 16 (H.264 blocks), got {width}x{height}")
    picks = set(np.linspace(0, report.n_frames - 1, min(sheet_frames, report.n_frames)).round().astype(int))
    sheet: list[np.ndarray] = []
    t0 = time.perf_counter()
    n = 0
    with atomic_path(path, suffix=".mp4") as tmp:
        writer = imageio.get_writer(tmp, format="FFMPEG", fps=report.fps, codec="libx264", quality=7,
                                    macro_block_size=16)
        try:
            for t, frame in enumerate(iter_frames(rig, report, width=width, height=height, camera=camera,
                                                  side_by_side=side_by_side)):
                writer.append_data(frame)
                if t in picks:
                    sheet.append(frame)
                n += 1
        finally:
            writer.close()
    elapsed = time.perf_counter() - t0
    out: dict[str, Any] = {"path": str(path), "frames": n, "render_fps": n / max(elapsed, 1e-9), "sheet": None}
    if sheet_path is not None:
        out["sheet"] = str(contact_sheet(sheet, sheet_path))
    return out


def contact_sheet(frames: Sequence[np.ndarray], path: str | Path, cols: int = 4) -> Path:
    """Tile ``frames`` (equal-sized RGB) into one PNG, row by row."""
    import imageio.v2 as imageio

    if not frames:
        raise RenderError("contact sheet: no frames")
    h, w, c = frames[0].shape
    rows = -(-len(frames) // cols)
    grid = np.zeros((rows * h, cols * w, c), dtype=np.uint8)
    for i, f in enumerate(frames):
        r, k = divmod(i, cols)
        grid[r * h:(r + 1) * h, k * w:(k + 1) * w] = f
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        imageio.imwrite(tmp, grid)
    return path


def plot_servos(report: PlaybackReport, path: str | Path) -> Path:
    """Per servo: target, sent (after the gate) and achieved angle over time, with the limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(report.servo_names)
    cols = 3
    rows = -(-n // cols)
    t = np.arange(report.n_frames) / report.fps
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 1.8 * rows), sharex=True, squeeze=False)
    for i, name in enumerate(report.servo_names):
        ax = axes[i // cols][i % cols]
        ax.axhspan(report.limits[i, 0], report.limits[i, 1], color="0.93", zorder=0)
        ax.plot(t, report.target_q[:, i], "k--", lw=1, label="target")
        ax.plot(t, report.sent_q[:, i], color="tab:orange", lw=1, label="sent (gate)")
        ax.plot(t, report.achieved_q[:, i], color="tab:blue", lw=1.2, label="achieved")
        ax.set_title(name, fontsize=8)
        ax.tick_params(labelsize=7)
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    axes[0][0].legend(fontsize=6, loc="upper right")
    fig.supxlabel("time (s)", fontsize=8)
    fig.supylabel("joint angle (rad)", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, suffix=path.suffix or ".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path
