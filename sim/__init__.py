"""sim: the MuJoCo face rig, its kinematics, a Backend over it, playback and rendering.

May use the ``robot.backend`` protocol and ``robot.config``; never imported by the nsa core.
"""

from __future__ import annotations

import ctypes
import logging
import os
from collections.abc import Callable, Mapping

# The shared library each offscreen backend loads (Debian: libegl1, libosmesa6).
GL_LIBRARIES = {"egl": ("libEGL.so.1", "libEGL.so"), "osmesa": ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so")}
GL_INSTALL_HINT = ("install EGL (apt install libegl1) or OSMesa (apt install libosmesa6) and set "
                   "MUJOCO_GL=egl or MUJOCO_GL=osmesa")


def loadable(names: tuple[str, ...]) -> bool:
    """Whether any of these shared libraries loads in this process."""
    for name in names:
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            continue
    return False


def choose_gl(environ: Mapping[str, str], has: Callable[[str], bool]) -> tuple[str, str | None]:
    """``(MUJOCO_GL value, why rendering cannot work or None)``; ``has(backend)`` says whether a
    backend's library loads. The user's own choice wins when its library is there; EGL, else
    OSMesa, otherwise. With neither, rendering is disabled so that the simulation still imports
    (MuJoCo fails at ``import mujoco`` when its chosen GL library is missing)."""
    want = environ.get("MUJOCO_GL", "").lower().strip()
    if want and want not in GL_LIBRARIES:
        return want, None  # glfw, disable, ...: MuJoCo's own business
    if want:
        if has(want):
            return want, None
        return "disable", f"MUJOCO_GL={want} but its library ({GL_LIBRARIES[want][0]}) is not installed"
    for backend in ("egl", "osmesa"):
        if has(backend):
            return backend, None
    return "disable", "neither libEGL nor libOSMesa is installed"


# MuJoCo fixes its GL backend when it is first imported: choose before any sim module imports it.
os.environ["MUJOCO_GL"], GL_PROBLEM = choose_gl(os.environ, lambda b: loadable(GL_LIBRARIES[b]))
# PyOpenGL (loaded by MuJoCo's EGL/OSMesa context) announces at INFO that an optional
# accelerator is absent: noise on every `nsa` command that touches the simulator.
logging.getLogger("OpenGL.acceleratesupport").setLevel(logging.WARNING)
