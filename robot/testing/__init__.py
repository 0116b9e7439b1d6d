"""A simulated Protocol 2.0 servo chain behind a fake serial port or a pty, and mock backends."""
