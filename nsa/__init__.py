"""nsa: voice-driven animation of non-speech articulations for animatronic heads.

The core package. It never imports ``robot``, ``sim``, ``mujoco``, ``dynamixel_sdk`` or
``sounddevice`` at module level; only :mod:`nsa.cli` wires the packages together.
"""

__version__ = "0.1.0"
