"""Errors of the robot package: one base, and the two errors at the wire (LeRobot style)."""

from __future__ import annotations


class RobotError(Exception):
    """Base of every error the robot package raises on purpose."""


class RigConfigError(RobotError, ValueError):
    """config/rig.toml (or a calibration file) is malformed: names the file, the field, the value."""


class CommError(RobotError, ConnectionError):
    """No reply or a garbled reply on the bus. Names the servo id, the register and the tries."""


class ServoFaultError(RobotError, RuntimeError):
    """The servo answered and reported a fault (hardware error bits or an instruction error)."""


class SafetyError(RobotError, RuntimeError):
    """The safety gate refused to go on (e.g. the bus cannot carry the frame rate)."""
