"""Raw depth units <-> metres: the fast rounding in `depth_m_to_raw` gives np.rint's integers bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from runtime.errors import FrameError
from runtime.frames.depth_units import depth_m_to_raw, is_lossless, raw_to_depth_m


def _reference(depth_m: np.ndarray, units_per_m: float) -> np.ndarray:
    return np.rint(np.asarray(depth_m, dtype=np.float64) * units_per_m).astype(np.uint16)


@pytest.mark.parametrize("scale_m, units", [(0.001, 1000.0), (0.0002, 5000.0), (0.00025, 4000.0)])
def test_rounding_matches_rint_on_renderer_depth_and_ties(scale_m: float, units: float) -> None:
    rng = np.random.default_rng(7)
    renderer = rng.uniform(0.0, 65535.0 / units, 200_000).astype(np.float32)  # non-integral: the slow case of rint
    ties = (np.arange(0, 4000) + 0.5) / units  # x.5 in units where float32 holds it (j/16 m at TUM's 5000 / m)
    exact = np.arange(0, 65536, 7) / units
    depth = np.concatenate([renderer, ties.astype(np.float32), exact.astype(np.float32), [0.0, -0.0]]).astype(
        np.float32)
    assert np.array_equal(depth_m_to_raw(depth, scale_m), _reference(depth, units))
    # the half-way values really are there, and go to the even neighbour
    tie = np.float32(0.0625)
    if float(tie) * units % 1 == 0.5:
        assert int(depth_m_to_raw(np.array([tie]), scale_m)[0]) % 2 == 0


def test_negative_depth_takes_the_reference_rounding() -> None:
    depth = np.array([[-0.0004, 1.2345], [2.0005, 0.0]], dtype=np.float32)
    assert np.array_equal(depth_m_to_raw(depth, 0.001), _reference(depth, 1000.0))


def test_out_of_range_depth_is_refused_with_the_fix() -> None:
    depth = np.array([1.0, 70.0, np.inf], dtype=np.float32)
    with pytest.raises(FrameError, match="does not fit 16 bits.*clip the far range"):
        depth_m_to_raw(depth, 0.001, "frame 3")


def test_round_trip_is_lossless_for_unit_depth_and_not_for_renderer_depth() -> None:
    raw = np.arange(0, 65536, 13, dtype=np.uint16).reshape(1, -1)
    depth = raw_to_depth_m(raw, 0.001)
    assert np.array_equal(depth_m_to_raw(depth, 0.001), raw)
    assert is_lossless(depth, 0.001)
    assert not is_lossless(depth + np.float32(0.0003), 0.001)
