"""`EncodeScratch`: float16 / float32 row buffers reused by the instance encoder's padded batches.

Each update gathers the float16 features of the re-encoded and the new instances (thousands of rows of D values)
and casts them to float32 for the encoder. Fresh arrays of that size are served by fresh pages from the kernel on
most calls (the allocator returns large blocks to it), and faulting them in cost as much as the gather and the cast
together; the buffers here are allocated once and reused. A buffer is only ever handed to one encoder call at a
time, and its contents are dead once the call returns (`encode_point_sets` copies the embeddings out).
"""

from __future__ import annotations

import numpy as np

DEFAULT_MAX_BYTES = 64 << 20  # above this a batch uses fresh arrays (a rare, large call should not pin its size)


class EncodeScratch:
    """Grow-only row buffers: `rows(n, d)` -> (float16 [n,d], float32 [n,d]) views, or None above `max_bytes`."""

    def __init__(self, max_bytes: int = DEFAULT_MAX_BYTES) -> None:
        if max_bytes <= 0:
            raise ValueError(f"scratch max_bytes must be > 0, got {max_bytes}")
        self.max_bytes = int(max_bytes)
        self._f16 = np.zeros((0, 0), np.float16)
        self._f32 = np.zeros((0, 0), np.float32)

    def rows(self, n: int, d: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Buffers of n rows of d values (contents undefined), or None when they would exceed `max_bytes`."""
        per_row = 6 * d  # float16 + float32
        if n * per_row > self.max_bytes:
            return None
        if self._f16.shape[1] != d or self._f16.shape[0] < n:
            cap = min(max(n, 2 * self._f16.shape[0] if self._f16.shape[1] == d else n), self.max_bytes // per_row)
            self._f16 = np.empty((cap, d), np.float16)
            self._f32 = np.empty((cap, d), np.float32)
        return self._f16[:n], self._f32[:n]

    def nbytes(self) -> int:
        return self._f16.nbytes + self._f32.nbytes
