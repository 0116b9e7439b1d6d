"""Live path: audio sources, ring buffer, the streaming pipeline and its timing."""
