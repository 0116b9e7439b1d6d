"""robot: servo backends (Dynamixel over dynamixel_sdk, a simulated Protocol 2.0 chain) and safety.

Never imports ``sim`` or ``mujoco``.
"""
