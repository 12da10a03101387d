"""A pybullet world for closed-loop tests and the demo: renders RGB, metric depth and instance masks from a base pose."""
