"""Errors of the robot package: one base, and the two errors at the wire (LeRobot style)."""

from __future__ import annotations


class RobotError(Exception):
    """Base of every error the robot package raises on purpose."""


class RigConfigError(RobotError, ValueError):
    """config/rig.toml (or a calibration file) is malformed: names the file, the field, the value."""


class UnknownServoError(RobotError, KeyError):
    """A target or a command named a servo that the rig does not have."""

    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0]) if self.args else ""


class _AtServo(RobotError):
    """Keyword attributes shared by the wire errors, so the gate can apply its fault policy.
    ``servo`` None: the whole bus. ``cause`` (CommError): timeout (no reply), corrupt (replies
    garbled: bad CRC or cut short), port (the serial port failed), bus (no servo answers)."""

    def __init__(self, message: str, *, servo: str | None = None, servo_id: int | None = None,
                 register: str | None = None, kind: str | None = None, cause: str | None = None):
        super().__init__(message)
        self.servo = servo
        self.servo_id = servo_id
        self.register = register
        self.kind = kind
        self.cause = cause


class CommError(_AtServo, ConnectionError):
    """No reply or a garbled reply on the bus. Names the servo id, the register and the tries."""

    def __init__(self, message: str, *, servo: str | None = None, servo_id: int | None = None,
                 register: str | None = None, kind: str = "comm", cause: str | None = None):
        super().__init__(message, servo=servo, servo_id=servo_id, register=register, kind=kind, cause=cause)


class ServoFaultError(_AtServo, RuntimeError):
    """The servo answered and reported a fault (hardware error bits or an instruction error).

    ``kind`` is one of the fault-policy keys of config/rig.toml (overheating, overload,
    input_voltage, electrical_shock, encoder) or ``instruction`` for a refused instruction."""


class SafetyError(RobotError, RuntimeError):
    """The safety gate refused to go on (e.g. the bus cannot carry the frame rate)."""
