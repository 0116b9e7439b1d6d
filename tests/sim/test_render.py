"""Offscreen rendering: real frames of the face that change when the jaw opens, an mp4 with every
frame, a contact sheet, servo plots; a clear RenderError for a missing camera."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sim.errors import RenderError
from sim.playback import play


def test_frames_are_not_empty_and_change_when_the_jaw_opens(face_rig, renderer_factory) -> None:
    qpos = np.zeros(face_rig.model.nq)
    qpos[face_rig.qpos_adr] = face_rig.neutral
    with renderer_factory(width=160, height=128) as fr:
        closed = fr.render(qpos).astype(float)
        qpos[face_rig.qpos_adr[face_rig.servo_names.index("jaw")]] = 0.4
        opened = fr.render(qpos).astype(float)
    assert closed.shape == (128, 160, 3)
    assert closed.std() > 10  # a face on a backdrop, not a blank image
    diff = np.abs(opened - closed).mean(axis=2)
    lower, upper = diff[64:].mean(), diff[:40].mean()
    print(f"mean pixel change: lower half {lower:.2f}, top rows {upper:.2f}")
    assert lower > 2.0 and lower > 10 * upper  # the jaw region changes, the forehead does not


def test_video_sheet_and_plots(face_rig, renderer_factory, smooth_poses, tmp_path: Path) -> None:
    import imageio.v2 as imageio

    from sim.render import plot_servos, render_video

    rep = play(smooth_poses(24), 60.0)
    out = render_video(face_rig, rep, tmp_path / "play.mp4", width=160, height=128,
                       sheet_path=tmp_path / "sheet.png", sheet_frames=4)
    assert out["frames"] == 24 and out["render_fps"] > 0
    reader = imageio.get_reader(tmp_path / "play.mp4")
    frames = [f for f in reader]
    reader.close()
    assert len(frames) == 24 and frames[0].shape == (128, 320, 3)  # rig | markers side by side
    sheet = imageio.imread(tmp_path / "sheet.png")
    assert sheet.shape[:2] == (128, 4 * 320)
    png = plot_servos(rep, tmp_path / "servos.png")
    assert png.stat().st_size > 10_000
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_unknown_camera_and_bad_size(face_rig, renderer_factory, smooth_poses, tmp_path: Path) -> None:
    from sim.render import FaceRenderer, render_video

    with pytest.raises(RenderError, match="no camera 'side'.*face"):
        FaceRenderer(face_rig, camera="side")
    with pytest.raises(RenderError, match="multiple of 16"):
        render_video(face_rig, play(smooth_poses(4), 60.0), tmp_path / "x.mp4", width=100, height=100)
    assert not (tmp_path / "x.mp4").exists()


def test_gl_backend_choice() -> None:
    from sim.gl import choose_gl

    libs = lambda *have: (lambda backend: backend in have)  # noqa: E731
    assert choose_gl({"MUJOCO_GL": "glfw"}, libs()) == ("glfw", None)  # not ours to judge
    assert choose_gl({"MUJOCO_GL": "osmesa"}, libs("egl", "osmesa")) == ("osmesa", None)  # the user's wins
    assert choose_gl({}, libs("egl", "osmesa")) == ("egl", None)
    assert choose_gl({}, libs("osmesa")) == ("osmesa", None)
    gl, why = choose_gl({"MUJOCO_GL": "osmesa"}, libs("egl"))
    assert gl == "disable" and "libOSMesa" in why  # the simulation must still import
    gl, why = choose_gl({}, libs())
    assert gl == "disable" and "neither" in why


def test_osmesa_renders_or_says_what_to_install() -> None:
    """In a fresh process with MUJOCO_GL=osmesa: a frame if libOSMesa is installed, otherwise the
    simulation still imports and rendering is a RenderError naming the packages to install."""
    import os
    import subprocess
    import sys

    code = ("import sim.gl\nfrom sim.rig import FaceRig\nfrom sim.render import FaceRenderer\n"
            "from sim.errors import RenderError\nimport numpy as np\nrig = FaceRig.from_xml_path()\n"
            "from sim.backend import SimBackend\nwith SimBackend() as b:\n    b.advance(0.1)\n"
            "try:\n    fr = FaceRenderer(rig, 64, 48)\nexcept RenderError as e:\n    print('ERR', e)\n"
            "else:\n    with fr:\n        print('STD', fr.render(np.zeros(rig.model.nq)).std())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"})
    assert out.returncode == 0, out.stderr[-2000:]
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith(("STD", "ERR")))
    if line.startswith("ERR"):
        assert "MUJOCO_GL=osmesa" in line and "libosmesa6" in line and "libegl1" in line
    else:
        assert float(line.split()[1]) > 5
