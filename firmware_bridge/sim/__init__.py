"""Simulated base firmwares, faithful to their wire protocols, for tests, benchmarks and the closed-loop demo."""
