"""Dynamixel Protocol 2.0 over dynamixel_sdk: control tables (``tables``), units, the bus (``bus``),
the backend (``backend.DynamixelBackend``), the bench tools (``tools``).

Ticks exist only inside this package; everything outside speaks radians of joint angle. Nothing
is imported here, so reading the control tables (``robot.config`` does, for its schema) does not
pull in the backend, which reads ``robot.config``.
"""
