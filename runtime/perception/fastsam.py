"""FastSAM (YOLOv8-seg) "everything" post-processing and the reference's 24x24 label-map rules, numpy + OpenCV only.

Follows what the public code runs (reference §4.1, onnx-export.md §6; Ultralytics 8.0 `non_max_suppression`,
FastSAM `postprocess`, `process_mask_native`):
1. `output0[0].T` rows `[cx, cy, w, h, score, 32 coefficients]`; keep score > conf (0.4); xywh -> xyxy.
2. Greedy NMS in descending score order (ties keep anchor order), IoU > iou (0.8) suppressed, first `max_det` (300).
3. Full-image-box rule: box edges within 20 px of the input border are snapped to it (FastSAM's
   `adjust_bboxes_to_image_border` works in place, so the snapped boxes are the ones used afterwards); a box whose IoU
   with the whole input exceeds 0.9 becomes the whole input, keeping its score and coefficients. (The public code
   raises when two boxes qualify and then falls back to one segment; here each one is replaced.)
4. Boxes leave the letterbox: `(b - pad) / gain`, clipped to the crop.
5. Masks: `sigmoid(coef @ protos)`, the prototype's pad rows/cols cut, bilinear (half-pixel) to the crop size,
   zeroed outside the box (`x1 <= col < x2`, `y1 <= row < y2`), `> 0.5`.
Label map: every pixel starts at 0, mask g writes g in NMS order (later, lower-scoring masks overwrite earlier ones,
uncovered pixels stay with mask 0); the grid samples pixel `(cell_px r, cell_px c)`; labels present are renumbered
0..K-1 ascending. No detection gives one segment (all zeros).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from runtime.errors import FrameError
from runtime.perception.preprocess import Letterbox

CONF = 0.4
IOU = 0.8
MAX_DET = 300
FULL_BOX_IOU = 0.9
BORDER_SNAP_PX = 20


@dataclass
class Detections:
    """Kept detections in NMS order: boxes [K,4] xyxy in crop pixels, scores [K], masks [K,h,w] bool (crop size)."""

    boxes: np.ndarray
    scores: np.ndarray
    masks: np.ndarray

    def __len__(self) -> int:
        return int(self.scores.shape[0])


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[N, M] IoU of xyxy boxes (area = (x2-x1)(y2-y1), as torchvision)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    tl = np.maximum(a[:, None, :2], b[None, :, :2])
    br = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(br - tl, 0, None).prod(-1)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float, max_det: int) -> np.ndarray:
    """Indices kept by greedy NMS (`cv2.dnn.NMSBoxes`), highest score first (stable for ties), at most `max_det`.

    A box is suppressed by a kept one when their IoU exceeds `iou`; scores must be > 0 (they are > CONF here).
    """
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    b = np.asarray(boxes, np.float64)
    xywh = np.concatenate([b[:, :2], b[:, 2:] - b[:, :2]], axis=1)
    keep = cv2.dnn.NMSBoxes(xywh.tolist(), np.asarray(scores, np.float64).tolist(), 0.0, float(iou))
    return np.asarray(keep, dtype=np.int64).reshape(-1)[:max_det]


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


def postprocess(
    output0: np.ndarray,
    protos: np.ndarray,
    lb: Letterbox,
    conf: float = CONF,
    iou: float = IOU,
    max_det: int = MAX_DET,
) -> Detections:
    """Decode one YOLOv8-seg result (`output0 [1,4+1+32,A]`, `protos [1,32,S/4,S/4]`) into crop-space masks."""
    if output0.ndim != 3 or output0.shape[0] != 1 or protos.ndim != 4 or output0.shape[1] != 4 + 1 + protos.shape[1]:
        raise FrameError(
            f"FastSAM outputs have shapes {output0.shape} and {protos.shape}; expected [1,37,A] and [1,32,S/4,S/4] "
            "(a one-class YOLOv8-seg export)"
        )
    nm = protos.shape[1]
    p = output0[0].T.astype(np.float32)
    scores = p[:, 4]
    keep = scores > conf
    p = p[keep]
    h, w = lb.src_height, lb.src_width
    empty = Detections(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros((0, h, w), bool))
    if not len(p):
        return empty
    xy, wh = p[:, :2], p[:, 2:4]
    boxes = np.concatenate([xy - wh / 2, xy + wh / 2], axis=1)
    idx = nms(boxes, p[:, 4], iou, max_det)
    boxes, scores, coefs = boxes[idx].copy(), p[idx, 4], p[idx, 5 : 5 + nm]

    s = float(lb.size)
    boxes[:, 0] = np.where(boxes[:, 0] < BORDER_SNAP_PX, 0, boxes[:, 0])
    boxes[:, 1] = np.where(boxes[:, 1] < BORDER_SNAP_PX, 0, boxes[:, 1])
    boxes[:, 2] = np.where(boxes[:, 2] > s - BORDER_SNAP_PX, s, boxes[:, 2])
    boxes[:, 3] = np.where(boxes[:, 3] > s - BORDER_SNAP_PX, s, boxes[:, 3])
    full = np.array([[0.0, 0.0, s, s]])
    critical = box_iou(full, boxes)[0] > FULL_BOX_IOU
    boxes[critical] = full

    boxes[:, [0, 2]] = np.clip((boxes[:, [0, 2]] - lb.pad_x) / lb.gain, 0, w)
    boxes[:, [1, 3]] = np.clip((boxes[:, [1, 3]] - lb.pad_y) / lb.gain, 0, h)

    c, mh, mw = protos.shape[1:]
    prob = _sigmoid(coefs @ protos[0].reshape(c, -1).astype(np.float32)).reshape(-1, mh, mw)
    g = min(mh / h, mw / w)
    pad_w, pad_h = (mw - w * g) / 2, (mh - h * g) / 2
    top, left, bottom, right = int(pad_h), int(pad_w), int(mh - pad_h), int(mw - pad_w)
    prob = prob[:, top:bottom, left:right]
    cols, rows = np.arange(w)[None, :], np.arange(h)[:, None]
    masks = np.zeros((len(idx), h, w), bool)
    for k in range(len(idx)):
        up = cv2.resize(prob[k].astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
        x1, y1, x2, y2 = boxes[k]
        inside = (cols >= x1) & (cols < x2) & (rows >= y1) & (rows < y2)
        masks[k] = (up > 0.5) & inside
    return Detections(boxes.astype(np.float32), scores.astype(np.float32), masks)


def label_image(masks: np.ndarray, height: int, width: int) -> np.ndarray:
    """Full-size label image by the reference rules: start at 0, mask g writes g (later masks win)."""
    labels = np.zeros((height, width), np.int32)
    for g in range(masks.shape[0]):
        labels[masks[g]] = g
    return labels


def labels_to_grid(labels: np.ndarray, grid: int = 24) -> np.ndarray:
    """Nearest down-sampling to grid x grid (pixel floor(r*H/grid), floor(c*W/grid)), labels renumbered ascending."""
    h, w = labels.shape
    rows = (np.arange(grid) * h) // grid
    cols = (np.arange(grid) * w) // grid
    sampled = labels[np.ix_(rows, cols)]
    _, renum = np.unique(sampled, return_inverse=True)
    return renum.reshape(grid, grid).astype(np.int32)


def segment_grid(det: Detections, grid: int = 24) -> np.ndarray:
    """The [grid, grid] int32 segment map of §4.1 from the detections; no detection -> one segment (zeros)."""
    h, w = det.masks.shape[1:] if det.masks.ndim == 3 else (grid, grid)
    if len(det) == 0:
        return np.zeros((grid, grid), np.int32)
    return labels_to_grid(label_image(det.masks, h, w), grid)
