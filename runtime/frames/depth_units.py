"""Raw integer depth <-> metres, computed one way everywhere so the same raw value always gives the same float32.

Depth is divided by the integer units-per-metre (1000 for a D435, 5000 for TUM) when the scale is one, so that
`raw / 1000` from an MCAP and `5 * raw / 5000` from a TUM folder give bit-identical metres.
"""

from __future__ import annotations

import numpy as np

from runtime.errors import FrameError

TUM_UNITS_PER_M = 5000
_RINT_SHIFT = 2.0 ** 52  # float64 spacing is 1 in [2**52, 2**53): adding then removing it rounds to an integer


def _units_per_m(depth_scale_m: float) -> float:
    upm = 1.0 / float(depth_scale_m)
    rounded = round(upm)
    return float(rounded) if rounded > 0 and abs(upm - rounded) <= 1e-6 * upm else upm


def raw_to_depth_m(raw: np.ndarray, depth_scale_m: float) -> np.ndarray:
    """Metric float32 depth of a raw uint16 image (0 stays 0 = invalid)."""
    return (np.asarray(raw, dtype=np.float64) / _units_per_m(depth_scale_m)).astype(np.float32)


def _scaled_rint(depth_m: np.ndarray, units_per_m: float) -> np.ndarray:
    """`np.rint(depth_m * units_per_m)` in float64, bit for bit (round half to even), without np.rint's cost.

    np.rint calls libm per element and takes ~7 ns a pixel on a renderer's non-integral depth (2 ms at 640x480, paid
    by the recorder and the remote codec every step); the 2**52 shift is the same IEEE rounding as vectorised adds.
    It holds for 0 <= x < 2**52 (larger values are integers already and stay above the 16-bit range; NaN stays NaN);
    an image with a negative value takes np.rint."""
    x = np.multiply(depth_m, units_per_m, dtype=np.float64)
    if x.size and np.less(x, 0.0).any():
        return np.rint(x)
    x += _RINT_SHIFT
    x -= _RINT_SHIFT
    return x


def depth_m_to_raw(depth_m: np.ndarray, depth_scale_m: float, where: str = "depth") -> np.ndarray:
    """uint16 raw depth in units of `depth_scale_m` (rounded); raises `FrameError` when depth exceeds the range."""
    raw = _scaled_rint(np.asarray(depth_m), _units_per_m(depth_scale_m))
    if raw.size and raw.max() > 65535:
        raise FrameError(
            f"{where}: depth {float(np.max(depth_m)):.2f} m does not fit 16 bits at {depth_scale_m:g} m per unit; "
            "clip the far range (e.g. the sim's max depth) or use a coarser depth scale"
        )
    return raw.astype(np.uint16)


def is_lossless(depth_m: np.ndarray, depth_scale_m: float) -> bool:
    """True when `depth_m` survives a round trip through raw units of `depth_scale_m` bit-exactly."""
    raw = _scaled_rint(np.asarray(depth_m), _units_per_m(depth_scale_m))
    if raw.size and raw.max() > 65535:
        return False
    return bool(np.array_equal(raw_to_depth_m(raw, depth_scale_m), np.asarray(depth_m, dtype=np.float32)))
