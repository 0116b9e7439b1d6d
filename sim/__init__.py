"""sim: the MuJoCo face rig, its kinematics, a Backend over it, playback and rendering.

May use the ``robot.backend`` protocol and ``robot.config``; never imported by the nsa core.
"""
