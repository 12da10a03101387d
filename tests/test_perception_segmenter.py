"""The weight-free segmenter on a hand-built scene and on the sim's ground-truth masks (lower floor than the bench)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.errors import ConfigError, FrameError
from runtime.geometry.crop import CropGeometry
from runtime.perception.segmenter import (
    DepthColorSegmenter,
    SegmenterConfig,
    best_match_iou,
    labels_to_cells,
    segment_image,
)


def _two_objects() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grey wall at 3 m; a red block at 1.5 m (rows 100..299, cols 200..399) and a same-grey block at 2.0 m
    (rows 300..419, cols 450..599) that only depth can separate."""
    rgb = np.full((480, 640, 3), 128, np.uint8)
    depth = np.full((480, 640), 3.0, np.float32)
    gt = np.zeros((480, 640), np.int32)
    rgb[100:300, 200:400] = (200, 30, 30)
    depth[100:300, 200:400] = 1.5
    gt[100:300, 200:400] = 1
    depth[300:420, 450:600] = 2.0
    gt[300:420, 450:600] = 2
    return rgb, depth, gt


def test_hand_built_scene_is_recovered() -> None:
    rgb, depth, gt = _two_objects()
    labels = segment_image(rgb, depth)
    assert labels.shape == (480, 640) and labels.dtype == np.int32
    assert labels.max() + 1 == 3, "wall, red block, grey block"
    ious = best_match_iou(labels, gt)
    assert set(ious) == {1, 2}
    assert min(ious.values()) > 0.97  # boundaries are exact up to the 2x working-resolution step


def test_colour_alone_separates_flat_regions() -> None:
    """Same depth everywhere (a poster on a wall): only the colour edge can cut, and it does."""
    rgb = np.full((240, 320, 3), 128, np.uint8)
    rgb[60:180, 80:240] = (30, 30, 200)
    depth = np.full((240, 320), 2.0, np.float32)
    gt = np.zeros((240, 320), np.int32)
    gt[60:180, 80:240] = 1
    assert best_match_iou(segment_image(rgb, depth), gt)[1] > 0.97


def test_cells_follow_the_crop() -> None:
    """640x480 crop keeps full columns 80..559; the red block (cols 200..399) must land in cells whose centres are
    inside it: centre u of column c is (14c + 7 + 56) / 0.7, rows v = (14r + 7) / 0.7."""
    rgb, depth, _ = _two_objects()
    g = CropGeometry.for_image(640, 480)
    cells = DepthColorSegmenter().cells(rgb, depth, g)
    assert cells.shape == (24, 24)
    u = (14 * np.arange(24) + 7 + 56) / 0.7
    v = (14 * np.arange(24) + 7) / 0.7
    in_red = ((v >= 100) & (v < 300))[:, None] & ((u >= 200) & (u < 400))[None, :]
    red_label = np.unique(cells[in_red])
    assert len(red_label) == 1 and not (cells[~in_red] == red_label[0]).any()
    assert sorted(np.unique(cells)) == list(range(cells.max() + 1)), "labels are dense 0..K-1"


def test_bad_input_and_config() -> None:
    with pytest.raises(FrameError, match="does not match colour"):
        segment_image(np.zeros((10, 10, 3), np.uint8), np.zeros((10, 11), np.float32))
    with pytest.raises(FrameError, match="RGB uint8"):
        segment_image(np.zeros((10, 10), np.uint8), np.zeros((10, 10), np.float32))
    with pytest.raises(ConfigError, match="color_delta"):
        SegmenterConfig(color_delta=0)
    with pytest.raises(ConfigError, match="work_width"):
        SegmenterConfig(work_width=4)
    with pytest.raises(FrameError, match="crop geometry"):
        labels_to_cells(np.zeros((10, 10), np.int32), CropGeometry.for_image(640, 480))


def test_sim_ground_truth_floor() -> None:
    """Views 1.8 m from sim objects; mean best-match IoU over GT objects > 2% of the image (the bench asks 0.6 over
    more frames; this floor is lower)."""
    pytest.importorskip("pybullet", reason="needs the [sim] extra")
    from sim.world import SimWorld

    ious: list[float] = []
    with SimWorld(seed=0) as world:
        for obj in world.objects[:6]:
            a = 0.3 + obj.id
            x, y = obj.xy[0] - 1.8 * math.cos(a), obj.xy[1] - 1.8 * math.sin(a)
            if world.room_at(x, y) is None or world.collides(x, y, 0.25):
                continue
            world.set_base_pose(x, y, a)
            rgb, depth, mask = world.render()
            ious += list(best_match_iou(segment_image(rgb, depth), mask).values())
    assert len(ious) >= 3, "the sim views must show some objects"
    assert float(np.mean(ious)) >= 0.5
