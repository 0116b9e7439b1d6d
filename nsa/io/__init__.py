"""Readers and writers for audio, motion capture and model files."""
