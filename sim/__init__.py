"""sim: the MuJoCo face rig, its kinematics, a Backend over it, playback and rendering.

May use the ``robot.backend`` protocol and ``robot.config``; never imported by the nsa core.
"""

from __future__ import annotations

import ctypes.util
import logging
import os


def _choose_gl() -> None:
    # MuJoCo picks its offscreen GL backend once, when it is first imported, from MUJOCO_GL:
    # so the choice (EGL, else OSMesa) is made here, before any sim module imports mujoco.
    # A user's own MUJOCO_GL always wins; sim.render turns a failure into a RenderError.
    if os.environ.get("MUJOCO_GL"):
        return
    if ctypes.util.find_library("EGL") is None and ctypes.util.find_library("OSMesa") is not None:
        os.environ["MUJOCO_GL"] = "osmesa"
    else:
        os.environ["MUJOCO_GL"] = "egl"


_choose_gl()
# PyOpenGL (loaded by MuJoCo's EGL/OSMesa context) announces at INFO that an optional
# accelerator is absent: noise on every `nsa` command that touches the simulator.
logging.getLogger("OpenGL.acceleratesupport").setLevel(logging.WARNING)
