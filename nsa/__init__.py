"""nsa: voice-driven animation of non-speech articulations for animatronic heads.

The core package. It never imports ``robot``, ``sim``, ``mujoco``, ``dynamixel_sdk`` or
``sounddevice`` at module level; only :mod:`nsa.cli` wires the packages together.
"""

# The one place nsa's version lives: pyproject.toml reads it (``[tool.setuptools.dynamic]``), `nsa
# --version` prints it and every ``--json`` document and stats file carries it as ``nsa_version``.
# The minor number is the session that made the release (0.33.0: session 33), so docs/JSON.md's
# "since session N" reads as "nsa_version >= 0.N" (tests/nsa/test_version.py holds the two together).
__version__ = "0.33.0"
