"""Euclidean norms of rows, bit-identical to `np.linalg.norm(x, axis=1)` for real arrays, in two numpy calls.

`np.linalg.norm` spends most of its time on argument handling (about eight numpy calls for one [N,3] array, each of
them slow right after a network run, when caches are cold). For real input it computes sqrt(sum(conj(x) * x)) along
the axis, and conj(x) of a real array is x, so sqrt(add.reduce(x * x)) gives the same bits.
"""

from __future__ import annotations

import numpy as np


def row_norms(x: np.ndarray) -> np.ndarray:
    """||x_i|| of each row of a real [N, K] float array (float dtype kept)."""
    return np.sqrt(np.add.reduce(x * x, axis=1))
