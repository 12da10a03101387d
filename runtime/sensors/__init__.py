"""Obstacle sources beside the camera (a 2D lidar), each with its driver; their simulated twins live in `sim/`."""
