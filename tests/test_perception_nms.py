"""`fastsam.nms` (OpenCV's NMSBoxes) keeps what the public code's greedy NMS keeps: same boxes, same order."""

from __future__ import annotations

import numpy as np

from runtime.perception.fastsam import box_iou, nms


def greedy_nms(boxes: np.ndarray, scores: np.ndarray, iou: float, max_det: int) -> list[int]:
    """Ultralytics' rule written out: highest score first (ties in input order), drop IoU > iou with a kept box."""
    order = sorted(range(len(scores)), key=lambda i: -scores[i])
    keep: list[int] = []
    for i in order:
        if all(box_iou(boxes[i : i + 1], boxes[k : k + 1])[0, 0] <= iou for k in keep):
            keep.append(i)
    return keep[:max_det]


def test_matches_greedy_nms_with_ties_and_caps() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(0, 40))
        xy = rng.uniform(0, 300, (n, 2))
        boxes = np.concatenate([xy, xy + rng.uniform(1, 150, (n, 2))], axis=1)
        scores = np.round(rng.uniform(0.41, 1.0, n), 1)  # rounded: many ties
        for iou, cap in ((0.8, 300), (0.3, 5)):
            assert nms(boxes, scores, iou, cap).tolist() == greedy_nms(boxes, scores, iou, cap)


def test_identical_boxes_keep_the_first_of_equal_score() -> None:
    boxes = np.array([[0, 0, 10, 10]] * 3, np.float64)
    assert nms(boxes, np.array([0.5, 0.9, 0.9]), 0.8, 300).tolist() == [1]
    assert nms(np.zeros((0, 4)), np.zeros(0), 0.8, 300).tolist() == []
