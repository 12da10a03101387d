"""float32 <-> float16 casts through OpenCV: bit-identical to numpy's `astype` (round to nearest even, inf on
overflow; checked over 20 M random bit patterns) and several times faster on CPUs with F16C, where numpy's cast is
scalar. The memory stores features in float16 and encodes them in float32, so
these casts run on every step. An OpenCV without float16 arithmetic (or one that rounds differently) is detected
once, on a probe of edge values, and numpy is used instead.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import cv2
import numpy as np


def _opencv_matches_numpy() -> bool:
    probe = np.array([[0.0, -0.0, 1.0, 65504.0, 65520.0, 1e9, 5.96e-8, 2.98e-8, 1.00048828125, 1.000732421875,
                       -3.14159, np.inf, -np.inf]], dtype=np.float32)
    try:
        half = cv2.multiply(probe, 1.0, dtype=cv2.CV_16F)
        back = cv2.multiply(half, 1.0, dtype=cv2.CV_32F)
    except cv2.error:
        return False
    with np.errstate(over="ignore"):
        want = probe.astype(np.float16)
    return (half.dtype == np.float16 and np.array_equal(half.view(np.uint16), want.view(np.uint16))
            and np.array_equal(back.view(np.uint32), want.astype(np.float32).view(np.uint32)))


_OPENCV = _opencv_matches_numpy()


def _opencv_casts_in_place() -> bool:
    """Whether `cv2.multiply(..., dst=out)` writes into a float32 `out` (a binding may reallocate instead)."""
    if not _OPENCV:
        return False
    out = np.zeros((2, 3), np.float32)
    got = cv2.multiply(np.ones((2, 3), np.float16), 1.0, dst=out, dtype=cv2.CV_32F)
    return bool(np.shares_memory(got, out) and (out == 1.0).all())


_OPENCV_IN_PLACE = _opencv_casts_in_place()


def _cast(a: np.ndarray, depth: int, dtype: type) -> np.ndarray:
    a = np.asarray(a)
    if a.size == 0 or a.ndim == 0 or not _OPENCV:
        return a.astype(dtype)
    flat = np.ascontiguousarray(a).reshape(-1, a.shape[-1]) if a.ndim > 1 else np.ascontiguousarray(a)[None]
    return cv2.multiply(flat, 1.0, dtype=depth).reshape(a.shape)


def to_float16(a: np.ndarray) -> np.ndarray:
    """`a.astype(np.float16)` for a float32 array (other dtypes go through numpy)."""
    a = np.asarray(a)
    return _cast(a, cv2.CV_16F, np.float16) if a.dtype == np.float32 else a.astype(np.float16)


def to_float32(a: np.ndarray) -> np.ndarray:
    """`a.astype(np.float32)` for a float16 array (other dtypes go through numpy)."""
    a = np.asarray(a)
    return _cast(a, cv2.CV_32F, np.float32) if a.dtype == np.float16 else a.astype(np.float32)


def to_float32_into(a: np.ndarray, out: np.ndarray, checked: bool = False) -> np.ndarray:
    """`out[...] = a.astype(np.float32)` for a float16 `a` [n,d] and a C-contiguous float32 `out` of its shape,
    written in place (the same bits as `to_float32`); returns `out`. A reused `out` saves the page faults of a
    fresh array on every call, which cost as much as the cast itself for the encoder's batches. `checked`: the
    caller made both arrays as required (C-contiguous 2-D float16 / float32 of one shape): no checks."""
    if checked and _OPENCV_IN_PLACE and a.size:
        cv2.multiply(a, 1.0, dst=out, dtype=cv2.CV_32F)
        return out
    if a.shape != out.shape or out.dtype != np.float32 or a.dtype != np.float16 or not out.flags.c_contiguous:
        raise ValueError(f"to_float32_into needs float16 {out.shape} into float32 C-contiguous, got {a.dtype} "
                         f"{a.shape} into {out.dtype} {out.shape}")
    if a.size == 0 or a.ndim != 2 or not _OPENCV:
        np.copyto(out, a)
        return out
    got = cv2.multiply(np.ascontiguousarray(a), 1.0, dst=out, dtype=cv2.CV_32F)
    if got is not out and not np.shares_memory(got, out):  # an OpenCV that reallocated: copy its result
        np.copyto(out, got)
    return out


_serial_lock = threading.Lock()
_serial_depth = 0
_serial_saved = 0


@contextmanager
def serial_casts() -> Iterator[None]:
    """Run OpenCV single-threaded inside (its thread count restored after; nested and concurrent uses nest).

    For many small casts in a row (the instance encoder's per-set rows, ~36 of [<=192, 768] per update): OpenCV
    splits each one over its thread pool, whose worker then spin-waits between calls: 0.5-0.7 ms of CPU per update
    of the paper bench, for no wall time saved on a [191, 768] cast (10-12 us either way)."""
    global _serial_depth, _serial_saved
    with _serial_lock:
        if _serial_depth == 0:
            _serial_saved = cv2.getNumThreads()
            cv2.setNumThreads(1)
        _serial_depth += 1
    try:
        yield
    finally:
        with _serial_lock:
            _serial_depth -= 1
            if _serial_depth == 0:
                cv2.setNumThreads(_serial_saved)
