"""The structure test's RANSAC hypotheses: point pairs drawn from one fixed random stream, for many sets at once.

Each segment's test starts a fresh `np.random.default_rng(0)` and draws its hypotheses as
`rng.choice(n, 2, replace=False)` (numpy's Floyd sampling: a bounded draw in [0, n-2], one in [0, n-1] that becomes
n-1 when it repeats the first, then a bounded draw in [0, 1] that swaps the pair), round after round on the same
stream. The stream is the same for every segment, so it is generated once and the bounded draws (Lemire's method:
the high word of u * range) are computed for every segment's size in one array operation. A draw that Lemire's
method would reject (low word below the range; about n / 2^32 per draw) is redone one draw at a time, exactly.
tests/test_memory_background.py checks the pairs against `Generator.choice`.
"""

from __future__ import annotations

import functools

import numpy as np

_LO32 = np.uint64(0xFFFFFFFF)
_SHIFT = np.uint64(32)


@functools.lru_cache(maxsize=4)
def stream_u32(length: int) -> np.ndarray:
    """The first `length` 32-bit draws of `default_rng(0)` (PCG64 hands out the low, then the high half of each
    64-bit output), as uint64 so that products with a range stay exact."""
    raw = np.random.default_rng(0).bit_generator.random_raw((length + 1) // 2)
    out = np.empty(2 * raw.size, np.uint64)
    out[0::2] = raw & _LO32
    out[1::2] = raw >> _SHIFT
    out.setflags(write=False)
    return out[:length]


def _bounded_exact(u: np.ndarray, pos: int, rng_excl: int) -> tuple[int, int]:
    """One draw in [0, rng_excl) by Lemire's method with its rejection loop; returns (value, next position)."""
    threshold = (2**32 - rng_excl) % rng_excl
    while True:
        m = int(u[pos]) * rng_excl
        pos += 1
        if (m & 0xFFFFFFFF) >= threshold:
            return m >> 32, pos


def _pairs_exact(n: int, offset: int, iters: int) -> tuple[np.ndarray, int]:
    """[iters, 2] pairs for a set of n points from stream position `offset`, one draw at a time."""
    u = stream_u32(offset + 3 * iters + 256)
    out = np.empty((iters, 2), np.int64)
    pos = offset
    for h in range(iters):
        a, pos = _bounded_exact(u, pos, n - 1)
        b, pos = _bounded_exact(u, pos, n)
        if b == a:
            b = n - 1
        swap, pos = _bounded_exact(u, pos, 2)
        out[h] = (b, a) if swap == 0 else (a, b)
    return out, pos


def hypothesis_pairs(sizes: np.ndarray, offsets: np.ndarray, iters: int) -> tuple[np.ndarray, np.ndarray]:
    """Per set s (of `sizes[s]` >= 2 points, its stream at `offsets[s]`): the [S, iters, 2] local index pairs that
    `iters` calls of `choice(n, 2, replace=False)` give, and the stream position after them. Every set's first wall
    round starts at the stream's start, where the pairs depend on the size alone: those are made once per size."""
    sizes = np.asarray(sizes, np.int64)
    offsets = np.asarray(offsets, np.int64)
    if sizes.size and not offsets.any():
        made = [_pairs_from_start(n, iters) for n in sizes.tolist()]
        return np.stack([m[0] for m in made]), np.array([m[1] for m in made], np.int64)
    return _pairs_vectorised(sizes, offsets, iters)


@functools.lru_cache(maxsize=4096)
def _pairs_from_start(n: int, iters: int) -> tuple[np.ndarray, int]:
    """`hypothesis_pairs` of one set of n points from stream position 0: ([iters, 2] read-only, position after)."""
    out, after = _pairs_vectorised(np.array([n], np.int64), np.zeros(1, np.int64), iters)
    pairs = out[0]
    pairs.setflags(write=False)
    return pairs, int(after[0])


def _pairs_vectorised(sizes: np.ndarray, offsets: np.ndarray, iters: int) -> tuple[np.ndarray, np.ndarray]:
    """`hypothesis_pairs` for every set in one array pass (sets whose draws may be rejected redone exactly)."""
    out = np.empty((sizes.size, iters, 2), np.int64)
    after = offsets + 3 * iters
    if sizes.size == 0:
        return out, after
    first = int(offsets.min())
    u = stream_u32(int(offsets.max()) + 3 * iters + 256)
    same = offsets == first
    block = u[first : first + 3 * iters].reshape(iters, 3)
    n = sizes[:, None].astype(np.uint64)
    m0 = block[None, :, 0] * (n - np.uint64(1))
    m1 = block[None, :, 1] * n
    v0 = (m0 >> _SHIFT).astype(np.int64)
    v1 = (m1 >> _SHIFT).astype(np.int64)
    v1 = np.where(v1 == v0, sizes[:, None] - 1, v1)
    swap = (block[None, :, 2] >> np.uint64(31)) == 0  # Lemire over [0, 2): the top bit
    out[..., 0] = np.where(swap, v1, v0)
    out[..., 1] = np.where(swap, v0, v1)
    # a low word below the range may be a rejection: redo those sets (and those on another stream position) exactly
    maybe = ((m0 & _LO32) < n - np.uint64(1)).any(axis=1) | ((m1 & _LO32) < n).any(axis=1) | ~same
    for s in np.flatnonzero(maybe).tolist():
        out[s], after[s] = _pairs_exact(int(sizes[s]), int(offsets[s]), iters)
    return out, after
