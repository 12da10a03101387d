"""`EncodeScratch`: float16 / float32 row buffers reused by the instance encoder's padded batches.

Each update gathers the float16 features of the re-encoded and the new instances (thousands of rows of D values)
and casts them to float32 for the encoder. Fresh arrays of that size are served by fresh pages from the kernel on
most calls (the allocator returns large blocks to it), and faulting them in cost as much as the gather and the cast
together; the buffers here are allocated once and reused. A buffer is only ever handed to one encoder call at a
time, and its contents are dead once the call returns (`encode_point_sets` copies the embeddings out). An encoder
that takes float16 features gets the float16 buffer itself (`half`): no float32 buffer is made for it.
"""

from __future__ import annotations

import numpy as np

DEFAULT_MAX_BYTES = 64 << 20  # above this a batch uses fresh arrays (a rare, large call should not pin its size)


class EncodeScratch:
    """Grow-only row buffers: `rows(n, d)` -> (float16 [n,d], float32 [n,d]) views, `half(n, d)` -> the float16
    one alone; None above `max_bytes`."""

    def __init__(self, max_bytes: int = DEFAULT_MAX_BYTES) -> None:
        if max_bytes <= 0:
            raise ValueError(f"scratch max_bytes must be > 0, got {max_bytes}")
        self.max_bytes = int(max_bytes)
        self._f16 = np.zeros((0, 0), np.float16)
        self._f32 = np.zeros((0, 0), np.float32)

    def rows(self, n: int, d: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Buffers of n rows of d values (contents undefined), or None when they would exceed `max_bytes`."""
        if n * 6 * d > self.max_bytes:  # float16 + float32
            return None
        self._f16 = _grown(self._f16, n, d, self.max_bytes // (6 * d))
        self._f32 = _grown(self._f32, n, d, self.max_bytes // (6 * d))
        return self._f16[:n], self._f32[:n]

    def half(self, n: int, d: int) -> np.ndarray | None:
        """A float16 buffer of n rows of d values (contents undefined), or None when it would exceed `max_bytes`."""
        if n * 2 * d > self.max_bytes:
            return None
        self._f16 = _grown(self._f16, n, d, self.max_bytes // (2 * d))
        return self._f16[:n]

    def nbytes(self) -> int:
        return self._f16.nbytes + self._f32.nbytes


def _grown(buf: np.ndarray, n: int, d: int, max_rows: int) -> np.ndarray:
    """`buf` when it holds n rows of d values, else a new one of its dtype: twice its rows, at least n, at most
    `max_rows` (fresh when d changes)."""
    if buf.shape[1] == d and buf.shape[0] >= n:
        return buf
    cap = min(max(n, 2 * buf.shape[0] if buf.shape[1] == d else n), max_rows)
    return np.empty((cap, d), buf.dtype)
