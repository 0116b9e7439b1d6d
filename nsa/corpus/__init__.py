"""Synthetic audio-visual performers: source-filter voice, marker kinematics, actions."""
