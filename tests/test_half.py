"""The OpenCV half-precision casts give exactly numpy's bits (the memory's stored features depend on it)."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.half import to_float16, to_float32


def _bits_equal(a: np.ndarray, b: np.ndarray) -> None:
    assert a.dtype == b.dtype and a.shape == b.shape
    nan = np.isnan(a)
    np.testing.assert_array_equal(nan, np.isnan(b))  # NaN payloads may differ; NaN stays NaN
    view = np.uint16 if a.dtype == np.float16 else np.uint32
    np.testing.assert_array_equal(a.view(view)[~nan], b.view(view)[~nan])


def test_every_float16_round_trips_exactly() -> None:
    import runtime.half

    assert runtime.half._OPENCV, "this OpenCV fails the float16 probe: the casts fall back to numpy (8x slower)"
    h = np.arange(2**16, dtype=np.uint32).astype(np.uint16).view(np.float16).reshape(256, 256)
    _bits_equal(to_float32(h), h.astype(np.float32))


@pytest.mark.filterwarnings("ignore:overflow")
def test_random_float32_bit_patterns_round_like_numpy() -> None:
    """Random bit patterns cover denormals, overflow to inf, NaN and ties (round to nearest even)."""
    bits = np.random.default_rng(3).integers(0, 2**32, 1_000_000, dtype=np.uint64).astype(np.uint32)
    x = bits.view(np.float32).reshape(1000, 1000)
    _bits_equal(to_float16(x), x.astype(np.float16))
    ties = (np.arange(1, 2049, dtype=np.float32) + np.float32(0.5)).reshape(-1, 1)  # exact halves above 1024
    _bits_equal(to_float16(ties * 2), (ties * 2).astype(np.float16))


@pytest.mark.parametrize("shape", [(7,), (24, 24, 512), (0, 512), (2, 3, 4, 5)])
def test_shapes_and_views(shape: tuple) -> None:
    x = np.random.default_rng(0).normal(size=shape).astype(np.float32)
    _bits_equal(to_float16(x), x.astype(np.float16))
    _bits_equal(to_float32(x.astype(np.float16)), x.astype(np.float16).astype(np.float32))
    strided = np.random.default_rng(1).normal(size=(50, 40)).astype(np.float32)[:, ::3]
    _bits_equal(to_float16(strided), strided.astype(np.float16))
    assert to_float16(np.arange(4)).dtype == np.float16  # other dtypes go through numpy


def test_cast_into_a_reused_buffer_gives_the_same_bits_in_place() -> None:
    from runtime.half import to_float32_into

    h = np.arange(2**16, dtype=np.uint32).astype(np.uint16).view(np.float16).reshape(256, 256)
    out = np.full((512, 256), 7.0, np.float32)  # a larger buffer: its first rows are written, the rest kept
    got = to_float32_into(h, out[:256])
    assert np.shares_memory(got, out)
    _bits_equal(out[:256], h.astype(np.float32))
    assert (out[256:] == 7.0).all()
    import runtime.half

    assert runtime.half._OPENCV_IN_PLACE, "this OpenCV does not cast into a given buffer: the fast path is off"
    out[:] = 7.0
    to_float32_into(h, out[256:], checked=True)  # the unchecked path the encoder batches take
    _bits_equal(out[256:], h.astype(np.float32))
    assert (out[:256] == 7.0).all()


def test_cast_into_a_wrong_buffer_says_what_it_needs() -> None:
    from runtime.half import to_float32_into

    h = np.zeros((4, 8), np.float16)
    with pytest.raises(ValueError, match="float16 .* into float32 C-contiguous"):
        to_float32_into(h, np.zeros((4, 9), np.float32))
    with pytest.raises(ValueError, match="C-contiguous"):
        to_float32_into(h, np.zeros((4, 16), np.float32)[:, ::2])


def test_serial_casts_run_opencv_on_one_thread_and_restore_its_count() -> None:
    import threading

    import cv2

    from runtime.half import serial_casts, to_float32_into

    before = cv2.getNumThreads()
    cv2.setNumThreads(2)
    try:
        h = np.arange(4 * 768, dtype=np.float32).reshape(4, 768).astype(np.float16)
        out = np.empty((4, 768), np.float32)
        with serial_casts():
            assert cv2.getNumThreads() == 1
            with serial_casts():  # nested: still one thread, and the outer exit restores
                to_float32_into(h, out, checked=True)
            assert cv2.getNumThreads() == 1
        _bits_equal(out, h.astype(np.float32))
        assert cv2.getNumThreads() == 2
        with pytest.raises(RuntimeError), serial_casts():
            raise RuntimeError("a failed cast")
        assert cv2.getNumThreads() == 2, "an exception inside must not leave OpenCV single-threaded"
        # two threads entering and leaving in any order never leave OpenCV single-threaded afterwards
        inside = threading.Barrier(2)

        def work() -> None:
            with serial_casts():
                inside.wait(timeout=10)

        threads = [threading.Thread(target=work) for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=10)
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)
