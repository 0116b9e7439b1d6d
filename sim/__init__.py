"""sim: the MuJoCo face rig, its kinematics, a Backend over it, playback and rendering.

May use the ``robot.backend`` protocol and ``robot.config``; never imported by the nsa core.
Importing the package loads nothing: MuJoCo comes with ``sim.rig``/``sim.backend``, and the GL
backend is chosen by ``sim.gl``, which only what renders imports (before MuJoCo).
"""
