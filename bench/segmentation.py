"""Segmenter quality per scene family and seed set, and the methods it is compared with (used by bench/perception.py).

Two families: "primitives" (`sim.layout`: plain-coloured boxes, cylinders, spheres, a table, a shelf) and "looks"
(`sim.looks`: checkered and striped surfaces, two-tone robots, a dark car on a light tiled floor, a shelf with
compartments, thin objects, clutter). Each has a tuning and a held-out seed set fixed in code; the segmenter's
thresholds come from the tuning seeds only, and the held-out figures are the ones the goals judge.

Views: the base 1.8 m from every object, facing it from two bearings, kept where an object covers > 2% of the image.
Quality: mean best-match IoU over ground-truth instances covering > 2% of a view (`best_match_iou`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import cv2
import numpy as np

View = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # rgb, depth_m, instance_mask, K


def seed_sets() -> dict[str, dict[str, tuple[int, ...]]]:
    from sim.looks import LOOKS_HELDOUT_SEEDS, LOOKS_TUNING_SEEDS
    from sim.scenarios import HELDOUT_SEEDS, TUNING_SEEDS

    return {"primitives": {"tuning": TUNING_SEEDS, "heldout": HELDOUT_SEEDS},
            "looks": {"tuning": LOOKS_TUNING_SEEDS, "heldout": LOOKS_HELDOUT_SEEDS}}


def views_of(family: str, seed: int, max_views: int = 12) -> list[View]:
    """The benchmark's views of one seed of one family."""
    from sim.looks import make_looks_layout
    from sim.world import SimWorld

    layout = make_looks_layout(seed) if family == "looks" else None
    views: list[View] = []
    with SimWorld(seed=seed, layout=layout) as w:
        for o in w.objects:
            for ang in (0.3, 2.5):
                a = ang + o.id
                x, y = o.xy[0] - 1.8 * math.cos(a), o.xy[1] - 1.8 * math.sin(a)
                if w.room_at(x, y) is None or w.collides(x, y, 0.25):
                    continue
                w.set_base_pose(x, y, a)
                rgb, depth, mask = w.render()
                if any(i and (mask == i).mean() > 0.02 for i in np.unique(mask)):
                    views.append((rgb, depth, mask, w.K.copy()))
                if len(views) >= max_views:
                    return views
    return views


def _cc_labels(mask_cut: np.ndarray) -> np.ndarray:
    return cv2.connectedComponents((~mask_cut).astype(np.uint8), connectivity=4)[1]


def method_table() -> dict[str, Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | str]:
    """name -> labels(rgb, depth_m, K), or a string saying why the method is not available here."""
    from runtime.perception.segmenter import SegmenterConfig, segment_image

    legacy = SegmenterConfig(
        normal_deg=35.0, merge_chroma=12.0, merge_lab=False, pattern_min=0, enclosed_frac=0.0, part_max_frac=0.0
    )
    methods: dict[str, Callable | str] = {
        "depth_color": lambda rgb, d, K: segment_image(rgb, d, K=K),
        "depth_color_chroma_merge": lambda rgb, d, K: segment_image(rgb, d, legacy, K=K),
    }

    def meanshift(rgb: np.ndarray, d: np.ndarray, K: np.ndarray) -> np.ndarray:
        """OpenCV's mean-shift filtering at 320x240, then 4-connected regions of equal quantised Lab (flood fill)."""
        small = cv2.resize(rgb, (320, 240), interpolation=cv2.INTER_AREA)
        f = cv2.pyrMeanShiftFiltering(small, 8, 16)
        q = (cv2.cvtColor(f, cv2.COLOR_RGB2LAB) // 12).astype(np.int32)
        key = (q[..., 0] * 32 + q[..., 1]) * 32 + q[..., 2]
        cut = np.zeros(key.shape, bool)
        cut[:, :-1] |= key[:, 1:] != key[:, :-1]
        cut[:-1] |= key[1:] != key[:-1]
        lab = _cc_labels(cut)
        return cv2.resize(lab.astype(np.int32), rgb.shape[1::-1], interpolation=cv2.INTER_NEAREST)

    methods["opencv_meanshift"] = meanshift
    try:
        from skimage.segmentation import felzenszwalb, slic
    except ImportError:
        methods["skimage_felzenszwalb"] = "not installed (scikit-image)"
        methods["skimage_slic"] = "not installed (scikit-image)"
        return methods

    def fz(rgb: np.ndarray, d: np.ndarray, K: np.ndarray) -> np.ndarray:
        small = cv2.resize(rgb, (320, 240), interpolation=cv2.INTER_AREA)
        lab = felzenszwalb(small, scale=300, sigma=0.8, min_size=150).astype(np.int32)
        return cv2.resize(lab, rgb.shape[1::-1], interpolation=cv2.INTER_NEAREST)

    def sl(rgb: np.ndarray, d: np.ndarray, K: np.ndarray) -> np.ndarray:
        """SLIC on colour plus scaled depth as a fourth channel (RGB-D superpixels)."""
        small = cv2.resize(rgb, (320, 240), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
        ds = cv2.resize(d, (320, 240), interpolation=cv2.INTER_NEAREST)[..., None] / 3.0
        lab = slic(np.concatenate([small, ds], 2), n_segments=40, compactness=0.3, channel_axis=-1,
                   convert2lab=False, start_label=0).astype(np.int32)
        return cv2.resize(lab, rgb.shape[1::-1], interpolation=cv2.INTER_NEAREST)

    methods["skimage_felzenszwalb"] = fz
    methods["skimage_slic"] = sl
    return methods


def score(fn: Callable, views: list[View]) -> tuple[float, int, list[float]]:
    """(mean best-match IoU over the views' GT objects, object count, CPU ms per frame)."""
    from runtime.perception.segmenter import best_match_iou

    ious: list[float] = []
    cpu_ms: list[float] = []
    for rgb, depth, mask, K in views:
        t0 = time.process_time()
        labels = fn(rgb, depth, K)
        cpu_ms.append(1e3 * (time.process_time() - t0))
        ious += list(best_match_iou(labels, mask).values())
    return (float(np.mean(ious)) if ious else float("nan")), len(ious), cpu_ms


def quality_table(methods: dict, views: dict[str, dict[int, list[View]]], sets: dict) -> dict:
    """{method: {family: {set: {"mean": .., "per_seed": {seed: ..}, "objects": n}}}} (+ "cpu_ms" samples)."""
    out: dict = {}
    for name, fn in methods.items():
        if isinstance(fn, str):
            out[name] = {"skipped": fn}
            continue
        res: dict = {}
        cpu: list[float] = []
        for family, by_set in sets.items():
            res[family] = {}
            for set_name, seeds in by_set.items():
                per_seed, all_iou_n, weighted = {}, 0, 0.0
                for s in seeds:
                    m, n, ms = score(fn, views[family][s])
                    per_seed[str(s)] = round(m, 4)
                    all_iou_n += n
                    weighted += m * n
                    cpu += ms
                res[family][set_name] = {"mean": round(weighted / max(all_iou_n, 1), 4), "per_seed": per_seed,
                                         "objects": all_iou_n}
        res["cpu_ms_p50"] = round(float(np.percentile(cpu, 50)), 2)
        res["cpu_ms_p95"] = round(float(np.percentile(cpu, 95)), 2)
        out[name] = res
    return out


def fastsam_method(onnx_path: str) -> Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """FastSAM "everything" masks on the whole frame from a user-given ONNX file (CPU), as a label image."""
    import onnxruntime as ort

    from runtime.perception import fastsam
    from runtime.perception.preprocess import fastsam_input

    sess = ort.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
    s = sess.get_inputs()[0].shape[2]
    size = s if isinstance(s, int) and s > 0 else 576

    def run(rgb: np.ndarray, d: np.ndarray, K: np.ndarray) -> np.ndarray:
        x, lb = fastsam_input(rgb, size, bgr=True)
        out0, out1 = sess.run(["output0", "output1"], {"images": x})
        det = fastsam.postprocess(out0, out1, lb)
        return fastsam.label_image(det.masks, rgb.shape[0], rgb.shape[1])

    return run
