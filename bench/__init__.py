"""Benchmarks (not tests): each module writes bench/results/<name>.json and compares against a baseline in one run."""
