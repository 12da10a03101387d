"""FastSAM post-processing driven by small ONNX graphs (onnx.helper) that emit planted boxes and prototypes.

Network input 576 (the reference's imgsz), prototypes 144x144, crop 336: gain 576/336, so input x 144 / 288 / 432
is crop x 84 / 168 / 252. Expected masks and grids below are worked out by hand from those numbers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from runtime.errors import FrameError
from runtime.perception.fastsam import labels_to_grid, postprocess, segment_grid
from runtime.perception.preprocess import fastsam_input

S, P, NM = 576, 144, 32


def _anchor(cx: float, cy: float, w: float, h: float, score: float, proto: int) -> np.ndarray:
    col = np.zeros(4 + 1 + NM, np.float32)
    col[:5] = [cx, cy, w, h, score]
    col[5 + proto] = 1.0
    return col


def _graph(anchors: list[np.ndarray], protos: np.ndarray, path: Path) -> Path:
    """A graph whose outputs are the planted tensors (plus 0 * mean(images), so the input is really consumed)."""
    out0 = np.stack(anchors, axis=1)[None].astype(np.float32)
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["c0", "z"], ["output0"]),
        helper.make_node("Add", ["c1", "z"], ["output1"]),
    ]
    graph = helper.make_graph(
        nodes,
        "planted_yolov8_seg",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, S, S])],
        [
            helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(out0.shape)),
            helper.make_tensor_value_info("output1", TensorProto.FLOAT, list(protos.shape)),
        ],
        initializer=[
            numpy_helper.from_array(out0, "c0"),
            numpy_helper.from_array(protos.astype(np.float32), "c1"),
            numpy_helper.from_array(np.array(0.0, np.float32), "zero"),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, path)
    return path


def _protos() -> np.ndarray:
    pr = np.full((1, NM, P, P), -10.0, np.float32)
    pr[0, 0] = 10.0  # proto 0: everywhere
    pr[0, 1, :36] = 10.0  # proto 1: the top quarter (proto rows 0..35 -> crop rows 0..83)
    pr[0, 2] = 10.0
    return pr


def _run(path: Path) -> tuple[np.ndarray, np.ndarray, object]:
    crop = np.zeros((336, 336, 3), np.uint8)
    x, lb = fastsam_input(crop, size=S, bgr=True)
    out0, out1 = ort.InferenceSession(str(path)).run(None, {"images": x})
    return out0, out1, lb


def test_planted_boxes_nms_masks_and_grid(tmp_path: Path) -> None:
    anchors = [
        _anchor(144, 288, 288, 576, 0.9, 0),  # A: left half (x 0..288), all rows
        _anchor(146, 288, 284, 570, 0.85, 0),  # near-duplicate of A: IoU > 0.8, suppressed
        _anchor(432, 144, 288, 288, 0.6, 1),  # B: top-right quadrant, proto limited to the top quarter
        _anchor(300, 300, 100, 100, 0.3, 2),  # below conf 0.4: dropped
        _anchor(288, 288, 288, 288, 0.5, 2),  # C: centre (x,y 144..432), lower score: overwrites A and B
    ]
    out0, out1, lb = _run(_graph(anchors, _protos(), tmp_path / "fastsam.onnx"))
    det = postprocess(out0, out1, lb)
    assert len(det) == 3
    np.testing.assert_allclose(det.scores, [0.9, 0.6, 0.5], rtol=1e-6)
    np.testing.assert_allclose(det.boxes[0], [0, 0, 168, 336], atol=1e-4)
    np.testing.assert_allclose(det.boxes[2], [84, 84, 252, 252], atol=1e-4)

    exp = np.zeros((3, 336, 336), bool)
    exp[0, :, :168] = True
    exp[1, :84, 168:] = True  # proto boundary at proto row 36 = crop row 84
    exp[2, 84:252, 84:252] = True
    np.testing.assert_array_equal(det.masks, exp)

    grid = segment_grid(det)
    r = np.arange(24)[:, None] * 14
    c = np.arange(24)[None, :] * 14
    want = np.zeros((24, 24), np.int32)
    want[(r < 84) & (c >= 168)] = 1
    want[(r >= 84) & (r < 252) & (c >= 84) & (c < 252)] = 2
    np.testing.assert_array_equal(grid, want)


def test_border_snap_and_full_image_box(tmp_path: Path) -> None:
    """x1 = 15 (< 20 px) snaps to 0; a 10..566 box (IoU with the whole input > 0.9) becomes the whole input."""
    pr = _protos()
    anchors = [
        _anchor((15 + 288) / 2, 288, 288 - 15, 576, 0.9, 0),  # x 15..288 -> snapped to 0..288
        _anchor(288, 288, 556, 556, 0.7, 1),  # x,y 10..566: full box, so its top-quarter proto is not cropped
    ]
    # the two boxes overlap with IoU ~0.5 < 0.8, both survive NMS
    out0, out1, lb = _run(_graph(anchors, pr, tmp_path / "full.onnx"))
    det = postprocess(out0, out1, lb)
    assert len(det) == 2
    np.testing.assert_allclose(det.boxes[0], [0, 0, 168, 336], atol=1e-4)
    np.testing.assert_allclose(det.boxes[1], [0, 0, 336, 336], atol=1e-4)
    assert det.masks[0][:, :9].all(), "snapped box keeps the columns left of x1=15/1.714=8.75"
    exp1 = np.zeros((336, 336), bool)
    exp1[:84, :] = True
    np.testing.assert_array_equal(det.masks[1], exp1)


def test_no_detection_is_one_segment(tmp_path: Path) -> None:
    out0, out1, lb = _run(_graph([_anchor(100, 100, 50, 50, 0.39, 0)], _protos(), tmp_path / "none.onnx"))
    det = postprocess(out0, out1, lb)
    assert len(det) == 0
    np.testing.assert_array_equal(segment_grid(det), np.zeros((24, 24), np.int32))


def test_max_det_keeps_the_best(tmp_path: Path) -> None:
    """Five disjoint boxes, max_det 2: the two highest scores survive, in score order."""
    anchors = [_anchor(60 + 110 * i, 60, 100, 100, s, 0) for i, s in enumerate([0.5, 0.9, 0.6, 0.8, 0.7])]
    out0, out1, lb = _run(_graph(anchors, _protos(), tmp_path / "five.onnx"))
    det = postprocess(out0, out1, lb, max_det=2)
    np.testing.assert_allclose(det.scores, [0.9, 0.8], rtol=1e-6)


def test_relabelling_is_ascending_and_dense() -> None:
    labels = np.zeros((48, 48), np.int32)
    labels[:, 24:] = 9
    labels[24:, :24] = 5
    labels[0, 0] = 7  # sampled (row 0, col 0) -> the only 7
    grid = labels_to_grid(labels, grid=4)  # samples rows/cols 0, 12, 24, 36
    want = np.array([[2, 0, 3, 3], [0, 0, 3, 3], [1, 1, 3, 3], [1, 1, 3, 3]])
    # present labels {0, 5, 7, 9} -> {0, 1, 2, 3}
    np.testing.assert_array_equal(grid, want)


def test_wrong_output_shapes_are_refused() -> None:
    crop = np.zeros((336, 336, 3), np.uint8)
    _, lb = fastsam_input(crop, size=S)
    with pytest.raises(FrameError, match=r"expected \[1,37,A\]"):
        postprocess(np.zeros((1, 84, 10), np.float32), np.zeros((1, 32, 144, 144), np.float32), lb)
