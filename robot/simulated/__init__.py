"""Test doubles for the robot package, in three tiers (each tested in tests/robot/):

- byte level: a simulated Protocol 2.0 servo chain behind a fake serial port or a pty, driven by
  the real dynamixel_sdk (``robot.simulated.chain``, ``robot.simulated.fakeport``, ``robot.simulated.pty``);
- bus level: ``robot.simulated.fakebus``;
- device level: :class:`MockBackend`, an in-memory Backend that records writes and injects faults.

Production code never imports this package's test suite; the package itself ships because
``--backend mock`` and ``--port`` against a simulated chain are user-facing.
"""

from robot.simulated.mock import MockBackend, WriteRecord

__all__ = ["MockBackend", "WriteRecord"]
