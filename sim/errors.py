"""Errors of the sim package."""

from __future__ import annotations


class SimError(Exception):
    """Base of every error the sim package raises on purpose."""


class RigModelError(SimError, ValueError):
    """The MJCF rig and config/rig.toml disagree, or the model does not compile."""


class DivergenceError(SimError, RuntimeError):
    """The simulation state became invalid (NaN/Inf or MuJoCo warnings); names the quantity."""


class RenderError(SimError, RuntimeError):
    """No offscreen GL backend works; the message says what to install (EGL or OSMesa)."""


class TargetError(SimError, ValueError):
    """A servo target that is not a finite number; names the servo and the value."""
