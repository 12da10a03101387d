"""`row_norms` gives the bits of `np.linalg.norm(x, axis=1)`, which the memory encoders' inputs were checked against."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.norms import row_norms


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("width", [1, 3, 7])
def test_row_norms_are_bit_identical_to_linalg_norm(dtype, width: int) -> None:
    rng = np.random.default_rng(width)
    for scale in (1e-20, 1e-3, 1.0, 1e3, 1e19):
        x = (rng.normal(size=(5000, width)) * scale).astype(dtype)
        x[::97] = 0.0
        with np.errstate(over="ignore"):  # float32 squares of 1e19 overflow to inf in both
            want = np.linalg.norm(x, axis=1)
            got = row_norms(x)
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got.view(np.uint8), want.view(np.uint8), err_msg=f"scale {scale}")
    strided = np.empty((100, 7), dtype)[:, :3]  # a column block of a wider array, as the encoders pass it
    strided[:] = rng.normal(size=(100, 3))
    np.testing.assert_array_equal(row_norms(strided), np.linalg.norm(strided, axis=1))


def test_row_norms_of_an_empty_array() -> None:
    assert row_norms(np.zeros((0, 3), np.float32)).shape == (0,)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_row_norms_of_three_columns_add_as_the_reduction_does_at_every_length(dtype) -> None:
    """The column-wise sum of the 3-wide case against numpy's reduction, at lengths where numpy's loops change
    (unrolled blocks, SIMD remainders), on a column block of a wider array and on a contiguous one."""
    rng = np.random.default_rng(7)
    for n in [*range(1, 70), 127, 128, 129, 1000, 4097, 8191, 8192, 8193]:
        wide = np.empty((n, 7), dtype)
        wide[:, :3] = rng.standard_normal((n, 3)) * rng.choice([1e-3, 1.0, 1e3], (n, 3))
        for x in (wide[:, :3], np.ascontiguousarray(wide[:, :3])):
            want = np.sqrt(np.add.reduce(x * x, axis=1))
            np.testing.assert_array_equal(row_norms(x).view(np.uint8), want.view(np.uint8), err_msg=f"n {n}")
