"""Motion the head can perform: joint-space trajectory planning within the servos' caps."""
