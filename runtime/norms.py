"""Euclidean norms of rows, bit-identical to `np.linalg.norm(x, axis=1)` for real arrays, in two numpy calls.

`np.linalg.norm` spends most of its time on argument handling (about eight numpy calls for one [N,3] array, each of
them slow right after a network run, when caches are cold). For real input it computes sqrt(sum(conj(x) * x)) along
the axis, and conj(x) of a real array is x, so sqrt(add.reduce(x * x)) gives the same bits.
"""

from __future__ import annotations

import numpy as np


def row_norms(x: np.ndarray) -> np.ndarray:
    """||x_i|| of each row of a real [N, K] float array (float dtype kept).

    For K = 3 (positions, the hot case) the squares are summed column by column, (x0^2 + x1^2) + x2^2: the order in
    which numpy's reduction adds a row of three (tests/test_norms.py), in three array operations instead of a
    reduction over a short inner axis, which costs several times more."""
    if x.ndim == 2 and x.shape[1] == 3 and x.dtype.kind == "f":
        x0, x1, x2 = x[:, 0], x[:, 1], x[:, 2]
        s = x0 * x0
        s += x1 * x1
        s += x2 * x2
        return np.sqrt(s, out=s)
    return np.sqrt(np.add.reduce(x * x, axis=1))
