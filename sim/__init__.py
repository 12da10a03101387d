"""A pybullet world for closed-loop tests and the demo: RGB, metric depth and instance masks from a base pose."""
