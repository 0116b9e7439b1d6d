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

    from sim.render import EventLabel, plot_servos, render_video

    rep = play(smooth_poses(24), 60.0)
    events = [EventLabel(0.1, 0.3, "laugh", 0.87, "P01-laugh")]
    out = render_video(face_rig, rep, tmp_path / "play.mp4", width=160, height=128, events=events,
                       sheet_path=tmp_path / "sheet.png", sheet_frames=4)
    assert out["frames"] == 12 and out["fps"] == 30.0 and out["render_fps"] > 0  # 0.4 s at 30 frames/s
    reader = imageio.get_reader(tmp_path / "play.mp4")
    frames = [f for f in reader]
    reader.close()
    assert len(frames) == 12 and frames[0].shape == (128, 320, 3)  # rig | markers side by side
    sheet = imageio.imread(tmp_path / "sheet.png")
    assert sheet.shape[:2] == (64, 4 * 80)  # tiles at half size, labelled
    png = plot_servos(rep, tmp_path / "servos.png", events=events)
    assert png.stat().st_size > 10_000
    assert not list(tmp_path.glob(".*"))  # no temporary files left behind


def test_video_is_640x512_at_30fps_with_its_sound_in_sync(face_rig, renderer_factory, tmp_path: Path) -> None:
    """A synthetic take: the jaw is commanded open at 1.0 s and the audio has a click at 1.0 s.
    The file read back (ffmpeg's own parser and decoder) has the size, rate and an audio stream,
    and the first frame where the jaw has moved is within one frame of the click."""
    import imageio.v2 as imageio

    from sim.render import VIDEO_FPS, render_video
    from sim.video import decode_audio, probe

    fps, t_click, sr = 60.0, 1.0, 16000
    q = np.repeat(face_rig.neutral[None], 90, axis=0)
    q[int(t_click * fps):, face_rig.servo_names.index("jaw")] = 0.4
    rep = play(q, fps, lead_frames=0, plan=False)  # the step as commanded: sync, not the planner, is measured
    audio = np.random.default_rng(0).normal(0, 1e-3, int(1.5 * sr)).astype(np.float32)
    c = int(t_click * sr)
    audio[c:c + 80] = 0.8  # a 5 ms click
    out = render_video(face_rig, rep, tmp_path / "sync.mp4", side_by_side=False, audio=(audio, sr))
    info = probe(tmp_path / "sync.mp4")
    print(f"probe: {info}; render {out['render_fps']:.1f} frames/s")
    assert (info.width, info.height) == (640, 512) and info.fps == VIDEO_FPS == 30.0
    assert info.frames == 45 and info.audio_codec == "aac"
    heard = decode_audio(tmp_path / "sync.mp4", sr)
    t_heard = np.flatnonzero(np.abs(heard) > 0.3)[0] / sr
    reader = imageio.get_reader(tmp_path / "sync.mp4")
    frames = np.stack([f for f in reader]).astype(float)
    reader.close()
    lower = np.abs(frames[:, 256:] - frames[0, 256:]).mean(axis=(1, 2, 3))  # the time label is at the top
    still = lower[1:int(t_click * info.fps) - 1]  # compression noise while nothing moves
    t_seen = np.flatnonzero(lower > 3 * still.max() + 0.02)[0] / info.fps
    print(f"click heard at {t_heard * 1e3:.1f} ms, jaw seen moving at {t_seen * 1e3:.1f} ms "
          f"(frame {t_seen * info.fps:.0f}); lower-half change per frame {np.round(lower[25:35], 2)}")
    assert abs(t_heard - t_click) < 1 / info.fps  # the track is not shifted ...
    assert abs(t_seen - t_heard) <= 1 / info.fps + 1e-6  # ... and picture and sound agree within a frame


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


def test_lids_close_over_the_eyes_and_the_mouth_opens_on_teeth(face_rig, renderer_factory) -> None:
    """Segmentation rendering on the face camera: the eyeballs show at neutral and the closed lids
    hide them; the open jaw shows teeth and the inside of the mouth, which a shut mouth hides."""
    import mujoco

    m = face_rig.model
    renderer_factory(width=64, height=48).close()  # skips when no GL backend works
    names = {m.geom(i).name: i for i in range(m.ngeom)}
    eyes = [names[n] for n in names if n.startswith(("eye_", "iris_", "pupil_"))]
    mouth = [names[n] for n in ("teeth_upper", "teeth_lower", "palate", "tongue", "mouth_floor")]
    r = mujoco.Renderer(m, 256, 320)
    r.enable_segmentation_rendering()
    d = mujoco.MjData(m)

    def visible(q: dict[str, float], ids: list[int]) -> int:
        d.qpos[face_rig.qpos_adr] = face_rig.neutral
        for k, v in q.items():
            d.qpos[face_rig.qpos_adr[face_rig.servo_names.index(k)]] = v
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        r.update_scene(d, camera="face")
        seg = r.render()
        geom = seg[..., 0][seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM]
        return int(np.isin(geom, ids).sum())

    try:
        open_eyes, shut_eyes = visible({}, eyes), visible({"lid_l": 1.2, "lid_r": 1.2}, eyes)
        shut_mouth, open_mouth = visible({"jaw": 0.0}, mouth), visible({"jaw": 0.45, "lower_lip": 0.3}, mouth)
    finally:
        r.close()
    print(f"eye pixels: open {open_eyes}, lids shut {shut_eyes}; mouth pixels: shut {shut_mouth}, open {open_mouth}")
    assert open_eyes > 100 and shut_eyes < 0.05 * open_eyes
    assert open_mouth > 150 and shut_mouth < 0.05 * open_mouth
