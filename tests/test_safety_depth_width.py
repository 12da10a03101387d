"""The safety layers deproject the depth stream before its alignment to colour (the real D435 recording): the depth
stream's view is wider than the colour stream's, which alignment crops."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyrealsense2", reason="needs the [realsense] extra")

from runtime.config.robot import ExtrinsicConfig  # noqa: E402
from runtime.safety.gate import UNALIGNED_DEPTH, depth_points_base  # noqa: E402
from runtime.sources.realsense_file import RealSenseFile  # noqa: E402

T_BASE_CAM = ExtrinsicConfig(xyz_m=(0.1, 0.0, 1.0), rpy_rad=(0.0, 0.0, 0.0)).T_base_cam()


def _half_width_deg(points: np.ndarray) -> float:
    bearing = np.degrees(np.arctan2(points[:, 1], points[:, 0] - 0.1))
    return float(max(np.percentile(bearing, 99.5), -np.percentile(bearing, 0.5)))


def test_safety_points_span_the_depth_streams_width_not_the_colour_crop(real_d435_bag: Path) -> None:
    with RealSenseFile(real_d435_bag) as src:
        frame = next(iter(src))
    depth_m, K_depth, T_color_depth = frame.extras[UNALIGNED_DEPTH]
    assert depth_m.shape == (480, 640) and K_depth[0, 0] == pytest.approx(390.43, abs=0.01)
    assert np.allclose(T_color_depth[:3, 3], [0.01431, 0.0006, 0.00061], atol=2e-4)  # the file's baseline
    wide = depth_points_base(frame, T_BASE_CAM, 2)
    aligned_only = replace(frame, extras={k: v for k, v in frame.extras.items() if k != UNALIGNED_DEPTH})
    narrow = depth_points_base(aligned_only, T_BASE_CAM, 2)
    colour_half_deg = math.degrees(math.atan(320 / frame.K[0, 0]))  # 27.6 deg
    depth_half_deg = math.degrees(math.atan(320 / K_depth[0, 0]))  # 39.3 deg
    assert _half_width_deg(narrow) <= colour_half_deg + 1.0
    assert _half_width_deg(wide) > colour_half_deg + 5.0 and _half_width_deg(wide) <= depth_half_deg + 1.0
    # where both see, they agree: the nearest points straight ahead, within a centimetre or two
    ahead = [p[np.abs(np.arctan2(p[:, 1], p[:, 0] - 0.1)) < math.radians(3)] for p in (wide, narrow)]
    assert abs(np.median(ahead[0][:, 0]) - np.median(ahead[1][:, 0])) < 0.03
