"""Offscreen pictures of the rig: frames, an mp4 with its sound and labels, a labelled contact
sheet, target-vs-sent-vs-achieved plots with the events marked.

The GL backend is chosen by ``sim.gl`` (imported here first) before MuJoCo loads (``MUJOCO_GL``:
EGL, else OSMesa); when no backend can make a context, every entry point raises RenderError
saying what to install. Markers arrive in mm of the head frame and are drawn as spheres moved
with the skull.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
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
# The video users see: 640 x 512 at 30 frames/s (the rig runs at 60; every other frame is shown).
VIDEO_SIZE = (640, 512)
VIDEO_FPS = 30.0


class FaceRenderer:
    """A mujoco.Renderer on the rig's ``face`` camera. Use as a context manager (frees the GL context)."""

    def __init__(self, rig: FaceRig, width: int = VIDEO_SIZE[0], height: int = VIDEO_SIZE[1], camera: str = "face"):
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
        self._markers_opt.skingroup[VISUAL_GROUP] = 0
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


class PoseRenderer:
    """Pictures of the rig at servo angles (rad, the rig file's servo order): the live view's
    rig. Make it and call it on one thread (its GL context belongs to that thread)."""

    def __init__(self, rig: FaceRig, width: int = 320, height: int = 256, camera: str = "face"):
        self.rig = rig
        self._fr = FaceRenderer(rig, width, height, camera)
        self._qpos = rig.model.qpos0.copy()

    def __call__(self, q: np.ndarray) -> np.ndarray:
        self._qpos[self.rig.qpos_adr] = q
        return self._fr.render(self._qpos)

    def close(self) -> None:
        self._fr.close()


@dataclass(frozen=True)
class EventLabel:
    """What the video and plots say about one detected event (times in s on the playback's clock)."""
    start_s: float
    end_s: float
    action: str
    confidence: float | None = None
    model: str | None = None

    @classmethod
    def from_event(cls, e: Mapping[str, Any], end_s: float) -> "EventLabel":
        """From a live/replay event record (``onset_s``, ``offset_s`` or None while open, ``action``,
        ``confidence``, ``model``)."""
        off = e.get("offset_s")
        return cls(float(e["onset_s"]), float(end_s if off is None else off), str(e.get("action") or "event"),
                   None if e.get("confidence") is None else float(e["confidence"]), e.get("model"))

    def text(self) -> str:
        conf = "" if self.confidence is None else f" {self.confidence:.2f}"
        return f"{self.action}{conf}"


def label_at(labels: Sequence[EventLabel], t: float) -> EventLabel | None:
    return next((e for e in labels if e.start_s <= t < e.end_s), None)


def _font(size: int) -> Any:
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except (OSError, TypeError):  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def annotate(frame: np.ndarray, lines: Sequence[tuple[str, tuple[int, int], tuple[int, int, int]]],
             size: int = 18) -> np.ndarray:
    """``frame`` with text drawn on a dark box behind each line; (text, (x, y), rgb) per line, x < 0
    counts from the right edge."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    font = _font(size)
    for text, (x, y), rgb in lines:
        box = draw.textbbox((0, 0), text, font=font)
        w, h = box[2] - box[0], box[3] - box[1]
        x = x if x >= 0 else frame.shape[1] + x - w
        draw.rectangle((x - 4, y - 3, x + w + 4, y + h + 5), fill=(0, 0, 0))
        draw.text((x - box[0], y - box[1]), text, font=font, fill=rgb)
    return np.asarray(img)


def frame_times(n_frames: int, fps: float, video_fps: float,
                seconds: tuple[float, float] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(times (K,) s, playback frame index (K,)) of the video's frames: frame k shows the state at
    start + k / video_fps, the playback frame nearest that time (so sound and picture agree)."""
    length = n_frames / fps
    start, end = (0.0, length) if seconds is None else (max(0.0, seconds[0]), min(length, seconds[1]))
    k = np.arange(int(np.floor((end - start) * video_fps + 1e-9)))
    t = start + k / video_fps
    return t, np.minimum(np.round(t * fps).astype(int), n_frames - 1)


def iter_frames(rig: FaceRig, report: PlaybackReport, *, width: int = VIDEO_SIZE[0], height: int = VIDEO_SIZE[1],
                camera: str = "face", side_by_side: bool = True, index: Sequence[int] | np.ndarray | None = None,
                ) -> Iterator[np.ndarray]:
    """Frames of a playback (every playback frame, or those in ``index``): the rig, and beside it
    (``side_by_side``) the achieved marker sites (green) against the input markers (orange; the
    target pose's sites when servos were played)."""
    reference = report.input_sites if report.input_sites is not None else report.target_sites
    with FaceRenderer(rig, width, height, camera) as fr:
        for t in (range(report.n_frames) if index is None else index):
            left = fr.render(report.qpos[t])
            if not side_by_side:
                yield left
                continue
            right = fr.render(report.qpos[t], markers_only=True,
                              markers=[(reference[t], INPUT_RGBA), (report.achieved_sites[t], ACHIEVED_RGBA)])
            yield np.concatenate([left, right], axis=1)


def render_video(rig: FaceRig, report: PlaybackReport, path: str | Path, *, width: int = VIDEO_SIZE[0],
                 height: int = VIDEO_SIZE[1], fps: float = VIDEO_FPS, camera: str = "face",
                 side_by_side: bool = True, audio: tuple[np.ndarray, int] | None = None,
                 events: Sequence[EventLabel] = (), seconds: tuple[float, float] | None = None,
                 title: str = "", sheet_path: str | Path | None = None, sheet_frames: int = 12,
                 sheet_times: Sequence[float] | None = None) -> dict[str, Any]:
    """Write the playback as an H.264 mp4 (atomically) at ``fps`` with its sound, and a labelled
    PNG contact sheet.

    ``audio`` (samples, sr) starts at the playback's frame 0; ``seconds`` (start, end) renders part
    of the playback (the audio cut to match). Each frame carries the time, ``title`` and the
    current event's action and confidence (``events``). ``side_by_side`` adds the marker view
    (input or target sites vs achieved). The sheet shows ``sheet_times`` (s) or ``sheet_frames``
    evenly spaced frames. Returns {path, frames, fps, size, seconds, render_fps, sheet}.
    """
    import tempfile

    from nsa.io.audio import save_audio
    from sim.video import VideoWriter

    path = Path(path)
    if width % 16 or height % 16:
        raise RenderError(f"video size must be a multiple of 16 (H.264 blocks), got {width}x{height}")
    times, index = frame_times(report.n_frames, report.fps, fps, seconds)
    if not len(times):
        raise RenderError(f"nothing to render: {report.n_frames} playback frames, seconds={seconds}")
    want = np.asarray(sheet_times, float) if sheet_times is not None else \
        np.linspace(times[0], times[-1], min(sheet_frames, len(times)))
    picks = {int(np.argmin(np.abs(times - w))) for w in want}
    sheet: list[tuple[np.ndarray, str]] = []
    t0 = time.perf_counter()
    out_w = width * (2 if side_by_side else 1)
    with tempfile.TemporaryDirectory(prefix="nsa_render_") as tmpdir, atomic_path(path, suffix=".mp4") as tmp:
        wav = None
        if audio is not None:
            samples, sr = audio
            a = int(round(times[0] * sr))
            clip = np.asarray(samples, dtype=np.float32)[a:a + int(round(len(times) / fps * sr))]
            wav = save_audio(Path(tmpdir) / "audio.wav", clip, int(sr))
        with VideoWriter(tmp, out_w, height, fps, audio_wav=wav) as writer:
            frames = iter_frames(rig, report, width=width, height=height, camera=camera, side_by_side=side_by_side,
                                 index=index)
            for k, (t, frame) in enumerate(zip(times, frames)):
                ev = label_at(events, t)
                lines = [(f"{t:6.2f} s", (10, 8), (230, 230, 230))]
                if title:
                    lines.append((title, (10, height - 30), (200, 200, 200)))
                if ev is not None:
                    lines.append((ev.text(), (-(out_w - width) - 10, 8), (255, 214, 90)))
                    if ev.model:
                        lines.append((f"model {ev.model}", (-(out_w - width) - 10, 34), (200, 200, 200)))
                if side_by_side:
                    lines.append(("markers: input/target (orange), achieved (green)", (width + 10, height - 30),
                                  (220, 220, 220)))
                writer.write(annotate(frame, lines))
                if k in picks:
                    sheet.append((frame[:, :width], f"{t:.2f} s  {ev.text() if ev else '-'}"))
    elapsed = time.perf_counter() - t0
    out: dict[str, Any] = {"path": str(path), "frames": len(times), "fps": fps, "size": [out_w, height],
                           "seconds": [float(times[0]), float(times[-1] + 1 / fps)],
                           "render_fps": len(times) / max(elapsed, 1e-9), "sheet": None}
    if sheet_path is not None:
        out["sheet"] = str(contact_sheet([f for f, _ in sheet], sheet_path, labels=[lab for _, lab in sheet]))
    return out


def contact_sheet(frames: Sequence[np.ndarray], path: str | Path, cols: int = 4,
                  labels: Sequence[str] | None = None, scale: float = 0.5, title: str = "") -> Path:
    """Tile ``frames`` (equal-sized RGB), row by row, at ``scale``, each with its label (e.g.
    time and action) and the sheet with a ``title``, into one PNG."""
    import imageio.v2 as imageio
    from PIL import Image

    if not frames:
        raise RenderError("contact sheet: no frames")
    h0, w0 = frames[0].shape[:2]
    w, h = max(16, int(w0 * scale)), max(16, int(h0 * scale))
    tiles = []
    for i, f in enumerate(frames):
        tile = np.asarray(Image.fromarray(f).resize((w, h), Image.Resampling.LANCZOS)) if (w, h) != (w0, h0) else f
        if labels is not None:
            tile = annotate(tile, [(labels[i], (6, 5), (255, 230, 150))], size=max(10, h // 18))
        tiles.append(tile)
    rows = -(-len(tiles) // cols)
    top = 34 if title else 0
    grid = np.full((top + rows * h, cols * w, 3), 16, dtype=np.uint8)
    for i, f in enumerate(tiles):
        r, k = divmod(i, cols)
        grid[top + r * h:top + (r + 1) * h, k * w:(k + 1) * w] = f
    if title:
        grid = annotate(grid, [(title, (8, 7), (255, 255, 255))], size=18)
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        imageio.imwrite(tmp, grid, format="PNG")
    return path


ACTION_COLOURS = {"laugh": "tab:orange", "cry": "tab:blue", "sneeze": "tab:green", "yawn": "tab:purple"}


def plot_servos(report: PlaybackReport, path: str | Path,
                events: Sequence[EventLabel | Mapping[str, Any]] = ()) -> Path:
    """Per servo: target, sent (after the gate) and achieved angle over time, with the limits and
    the detected events (labels or live event records) shaded and named."""
    labels = [e if isinstance(e, EventLabel) else EventLabel.from_event(e, report.sim_time_s) for e in events]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(report.servo_names)
    cols = 3
    rows = -(-n // cols)
    t = np.arange(report.n_frames) / report.fps
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 1.8 * rows + 0.6), sharex=True, squeeze=False)
    for i, name in enumerate(report.servo_names):
        ax = axes[i // cols][i % cols]
        ax.axhspan(report.limits[i, 0], report.limits[i, 1], color="0.93", zorder=0)
        for e in labels:
            ax.axvspan(e.start_s, e.end_s, color=ACTION_COLOURS.get(e.action, "0.6"), alpha=0.12, lw=0, zorder=0)
            if i < cols:
                ax.text(e.start_s, 1.02, e.text(), transform=ax.get_xaxis_transform(), fontsize=6,
                        color=ACTION_COLOURS.get(e.action, "0.3"), clip_on=False)
        ax.plot(t, report.target_q[:, i], "k--", lw=1, label="target")
        ax.plot(t, report.sent_q[:, i], color="tab:orange", lw=1, label="sent (gate)")
        ax.plot(t, report.achieved_q[:, i], color="tab:blue", lw=1.2, label="achieved")
        ax.set_title(f"{name} (rad)", fontsize=8, pad=9 if i < cols and labels else 4)
        ax.tick_params(labelsize=7)
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    axes[0][0].legend(fontsize=6, loc="lower left")
    fig.suptitle("Servo angles: target, sent by the safety gate, achieved"
                 + (" (shaded: detected events, action and confidence)" if labels else ""), fontsize=9)
    fig.supxlabel("time (s)", fontsize=8)
    fig.supylabel("joint angle (rad)", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path, suffix=path.suffix or ".png") as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path
