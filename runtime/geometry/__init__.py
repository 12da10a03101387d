"""Geometry shared by frames, perception, memory and safety: the CLIP crop grid and `T_a_b` rigid transforms."""
