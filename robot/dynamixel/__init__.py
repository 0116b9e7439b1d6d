"""Dynamixel Protocol 2.0 over dynamixel_sdk: control tables, units, the bus, the backend.

Ticks exist only inside this package; everything outside speaks radians of joint angle.
"""

from robot.dynamixel.backend import DynamixelBackend

__all__ = ["DynamixelBackend"]
