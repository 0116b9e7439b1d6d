"""The offscreen GL backend for rendering: chosen here, on import, before MuJoCo loads.

MuJoCo fixes its GL backend (``MUJOCO_GL``) when it is first imported, so whatever renders
imports this module before anything that imports ``mujoco`` (``sim.render`` does; nsa/cli.py
imports it first in the commands that render). Nothing else imports it: a command that only
simulates, or drives servos, never probes for GL libraries.
"""

from __future__ import annotations

import ctypes
import logging
import os
import sys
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


MUJOCO_GL, GL_PROBLEM = choose_gl(os.environ, lambda b: loadable(GL_LIBRARIES[b]))
if "mujoco" not in sys.modules:
    os.environ["MUJOCO_GL"] = MUJOCO_GL
elif GL_PROBLEM is None and os.environ.get("MUJOCO_GL", "").lower().strip() != MUJOCO_GL:
    # Too late to choose: MuJoCo already took its backend from the environment.
    GL_PROBLEM = ("MuJoCo was loaded before the GL backend was chosen (import sim.gl before "
                  "anything that imports mujoco)")
# PyOpenGL (loaded by MuJoCo's EGL/OSMesa context) announces at INFO that an optional
# accelerator is absent: noise on every command that renders.
logging.getLogger("OpenGL.acceleratesupport").setLevel(logging.WARNING)
