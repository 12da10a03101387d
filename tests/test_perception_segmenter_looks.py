"""The weight-free segmenter on looks it was not first built for: dark on light, checkers, a shelf's compartments.

Hand-built frames isolate one behaviour each; every one also runs with the joins switched off (the chroma-only merge
of before) to show the frame needs the behaviour. A sim view of the "looks" family checks the same on rendered data.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.perception.segmenter import SegmenterConfig, best_match_iou, segment_image

CHROMA_ONLY = SegmenterConfig(normal_deg=35.0, merge_chroma=12.0, merge_lab=False, pattern_min=0, enclosed_frac=0.0,
                              part_max_frac=0.0)


def _plane(colour: tuple[int, int, int], depth_m: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[:] = colour
    return rgb, np.full((480, 640), depth_m, np.float32), np.zeros((480, 640), np.int32)


def _segment_of(labels: np.ndarray, region: np.ndarray) -> int:
    ids, counts = np.unique(labels[region], return_counts=True)
    return int(ids[np.argmax(counts)])


def test_dark_mat_on_light_floor_stays_apart() -> None:
    """A black mat lying flat on a white floor (no depth step): same chroma, very different lightness."""
    rgb, depth, gt = _plane((235, 235, 230))
    rgb[200:360, 150:450] = (20, 20, 22)
    gt[200:360, 150:450] = 1
    assert best_match_iou(segment_image(rgb, depth), gt)[1] > 0.95
    assert best_match_iou(segment_image(rgb, depth, CHROMA_ONLY), gt)[1] < 0.5, "chroma alone joins them"


def test_checkered_patch_is_one_segment() -> None:
    """A red-and-white checker (32 px squares) on a flat blue wall: one segment, apart from the wall."""
    rgb, depth, gt = _plane((40, 70, 170))
    yy, xx = np.mgrid[0:192, 0:256]
    checker = ((yy // 32 + xx // 32) % 2 == 0)[..., None]
    rgb[144:336, 192:448] = np.where(checker, np.array([245, 245, 245], np.uint8), np.array([220, 40, 40], np.uint8))
    gt[144:336, 192:448] = 1
    labels = segment_image(rgb, depth)
    assert best_match_iou(labels, gt)[1] > 0.9
    assert _segment_of(labels, gt == 1) != _segment_of(labels, gt == 0)
    assert best_match_iou(segment_image(rgb, depth, CHROMA_ONLY), gt)[1] < 0.5, "squares stay apart without"


def test_fine_checker_far_away_is_one_segment() -> None:
    """8 px squares (4 px at the working size, each below the smallest region kept): the patch is still one segment,
    not shared out among whatever lies nearest."""
    rgb, depth, gt = _plane((40, 70, 170))
    yy, xx = np.mgrid[0:192, 0:256]
    checker = ((yy // 8 + xx // 8) % 2 == 0)[..., None]
    rgb[144:336, 192:448] = np.where(checker, np.array([245, 245, 245], np.uint8), np.array([220, 40, 40], np.uint8))
    gt[144:336, 192:448] = 1
    assert best_match_iou(segment_image(rgb, depth), gt)[1] > 0.9
    assert best_match_iou(segment_image(rgb, depth, SegmenterConfig(texture_blobs=False)), gt)[1] < 0.5


def _shelf(back_colour: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A wood frame at 2.0 m with a 2x2 grid of compartments whose back (0.3 m deeper) is `back_colour`, in front of
    a grey wall at 3.0 m."""
    rgb, depth, gt = _plane((150, 150, 155), 3.0)
    frame = (150, 95, 50)
    rgb[80:400, 160:480] = frame
    depth[80:400, 160:480] = 2.0
    gt[80:400, 160:480] = 1
    for r0 in (95, 245):
        for c0 in (175, 330):
            rgb[r0:r0 + 140, c0:c0 + 135] = back_colour
            depth[r0:r0 + 140, c0:c0 + 135] = 2.3
    return rgb, depth, gt


def test_shelf_cut_by_depth_steps_rejoins() -> None:
    rgb, depth, gt = _shelf((120, 76, 40))  # the back panel: the frame's wood in shade
    labels = segment_image(rgb, depth)
    assert best_match_iou(labels, gt)[1] > 0.95
    assert _segment_of(labels, gt == 1) != _segment_of(labels, gt == 0), "the wall stays apart"
    assert best_match_iou(segment_image(rgb, depth, CHROMA_ONLY), gt)[1] < 0.5, "the compartments stay apart"


def test_what_shows_through_a_frame_in_another_colour_stays_apart() -> None:
    """The same frame with a blue wall seen through its openings: not the frame's."""
    rgb, depth, gt = _shelf((40, 70, 170))
    labels = segment_image(rgb, depth)
    frame_only = np.zeros_like(gt)
    frame_only[gt == 1] = 1
    frame_only[(depth > 2.1) & (gt == 1)] = 0
    assert _segment_of(labels, (gt == 1) & (depth > 2.1)) != _segment_of(labels, frame_only == 1)


def test_sim_looks_views() -> None:
    """Rendered views of a looks tuning seed: the dark car is not the floor's segment and most of its pixels share
    one segment; over views of every object, the mean best-match IoU is above the chroma-only merge's."""
    pytest.importorskip("pybullet", reason="needs the [sim] extra")
    from sim.looks import LOOKS_TUNING_SEEDS, make_looks_layout
    from sim.world import SimWorld

    seed = LOOKS_TUNING_SEEDS[1]
    new, old = [], []
    with SimWorld(seed=seed, layout=make_looks_layout(seed)) as world:
        car = next(o for o in world.objects if o.kind == "car")
        for obj in world.objects:
            a = 0.3 + obj.id
            x, y = obj.xy[0] - 1.8 * math.cos(a), obj.xy[1] - 1.8 * math.sin(a)
            if world.room_at(x, y) is None or world.collides(x, y, 0.25):
                continue
            world.set_base_pose(x, y, a)
            rgb, depth, mask = world.render()
            labels = segment_image(rgb, depth, K=world.K)
            on_car, floor = mask == car.id, (mask == 0) & (np.arange(480)[:, None] > 400)
            if on_car.mean() > 0.02:
                assert _segment_of(labels, on_car) != _segment_of(labels, floor)
                assert (labels[on_car] == _segment_of(labels, on_car)).mean() > 0.5
            new += list(best_match_iou(labels, mask).values())
            old += list(best_match_iou(segment_image(rgb, depth, CHROMA_ONLY, K=world.K), mask).values())
    assert len(new) >= 6, "the views must show objects"
    assert np.mean(new) > np.mean(old) + 0.05
