"""Perception benchmark -> bench/results/perception.json.

Per-component p50 latency (pre-processing, memory CLIP, LLaVA vision tower, weight-free segmenter, whole stage) for
the tiny and demo builds; a paper-size random-weight CLIP ViT-L/14@336 at fp32 and int8 (per-channel dynamic);
the weight-free segmenter's mean best-match IoU and p50 time on sim views (one OpenCV thread); and the time the
overlapped stage saves over running CLIP and the segmenter back to back, measured in the same run on the same frames.

    .venv/bin/python -m bench.perception [--skip-paper-clip] [--repeats N] [--builds tiny,demo]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import cv2
import numpy as np

from bench.common import BenchRun, p50_ms

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results" / "perception.json"
# the exported graphs are timed too, so the export code and the model definitions count
CODE_PATHS = ("bench/perception.py", "runtime/perception", "runtime/geometry", "runtime/artifacts", "export",
              "models")
CACHE = REPO / "build" / "bench-cache"


def sim_views(max_frames: int = 24) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """(rgb, depth_m, instance_mask, K) for views 1.8 m from every sim object, seeds 0..2, where objects > 2% show."""
    from sim.world import SimWorld

    views = []
    for seed in range(3):
        with SimWorld(seed=seed) as w:
            K = w.K if hasattr(w, "K") else None
            for o in w.objects:
                for ang in (0.3, 2.5):
                    a = ang + o.id
                    x, y = o.xy[0] - 1.8 * math.cos(a), o.xy[1] - 1.8 * math.sin(a)
                    if w.room_at(x, y) is None or w.collides(x, y, 0.25):
                        continue
                    w.set_base_pose(x, y, a)
                    rgb, depth, mask = w.render()
                    if any(i and (mask == i).mean() > 0.02 for i in np.unique(mask)):
                        views.append((rgb, depth, mask, K))
                    if len(views) >= max_frames:
                        return views
    return views


def bench_segmenter(views, repeats: int) -> dict:
    from runtime.perception.segmenter import best_match_iou, segment_image

    cv2.setNumThreads(1)
    ious, times = [], []
    for rgb, depth, mask, K in views:
        labels = segment_image(rgb, depth, K=K)
        ious += list(best_match_iou(labels, mask).values())
        times.append(p50_ms(lambda r=rgb, d=depth, k=K: segment_image(r, d, K=k), max(3, repeats // 3)))
    cv2.setNumThreads(0)
    return {
        "segmenter_iou_mean": float(np.mean(ious)),
        "segmenter_iou_min": float(np.min(ious)),
        "segmenter_objects": len(ious),
        "segmenter_frames": len(views),
        "segmenter_ms_p50": float(np.median(times)),
        "segmenter_ms_max_frame_p50": float(np.max(times)),
        "segmenter_threads": 1,
        "targets": {"segmenter_iou_mean": ">= 0.6", "segmenter_ms_p50": "<= 30 ms (640x480, one core)"},
    }


def _build(preset: str, export_missing: bool) -> Path | None:
    """The fp32 build of `preset` from the shared test/bench cache (exported when missing and allowed)."""
    from runtime.artifacts.manifest import BuildError, load_build
    from tools.build_cache import CACHE_DIR, cached_build

    if not export_missing:
        try:
            return load_build(CACHE_DIR / f"{preset}-fp32").root
        except BuildError:
            return None
    return cached_build(preset, "fp32")


def bench_build(root: Path, views, repeats: int) -> dict:
    from runtime.artifacts.manifest import load_build
    from runtime.artifacts.sessions import SessionFactory
    from runtime.compat import get_compat
    from runtime.frames.frame import Frame
    from runtime.perception.preprocess import clip_pixel_values, resize_and_crop
    from runtime.perception.stage import Perception

    build = load_build(root)
    f = SessionFactory(build)
    prof = get_compat(build.compat)
    rgb, depth, _, K = views[0]
    K = K if K is not None else np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    frame = Frame(rgb=rgb, depth_m=depth, K=K, stamp_s=0.0, depth_scale_m=0.001)
    pv = clip_pixel_values(resize_and_crop(rgb))
    clip, vis = f.session("memory_clip"), f.session("vlm_vision")
    out = {
        "feature_dim": build.feature_dim,
        "provider": f.provider("memory_clip"),
        "threads": f.threads,
        "session_create_s": {n: f.timings(n)["create_s"] for n in ("memory_clip", "vlm_vision")},
        "warmup_s": {n: f.timings(n)["warmup_s"] for n in ("memory_clip", "vlm_vision")},
        "preprocess_ms_p50": p50_ms(lambda: clip_pixel_values(resize_and_crop(rgb)), repeats),
        "memory_clip_ms_p50": p50_ms(lambda: clip.run(["patch_features_ln_post"], {"pixel_values": pv}), repeats),
        "vlm_vision_ms_p50": p50_ms(lambda: vis.run(["patch_embeds"], {"pixel_values": pv}), repeats),
    }
    for overlap in (False, True):
        with Perception(f, prof, overlap=overlap) as perc:
            key = "overlapped" if overlap else "sequential"
            out[f"stage_{key}_ms_p50"] = p50_ms(lambda p=perc: p(frame), repeats)
    out["overlap_saving_ms"] = out["stage_sequential_ms_p50"] - out["stage_overlapped_ms_p50"]
    out["overlap_saving_frac"] = out["overlap_saving_ms"] / out["stage_sequential_ms_p50"]
    return out


def bench_paper_clip(repeats: int) -> dict:
    """Random-weight ViT-L/14@336 (303 M params), exported once into build/bench-cache, fp32 and int8 per-channel."""
    import onnxruntime as ort

    from runtime.artifacts.sessions import physical_cores

    fp32 = CACHE / "paper-clip" / "memory_clip.fp32.onnx"
    int8 = CACHE / "paper-clip" / "memory_clip.int8.onnx"
    if not fp32.exists():
        import torch

        from export.onnx_io import export_module
        from models.clip_visual import ClipVisual, ClipVisualConfig

        torch.manual_seed(0)
        model = ClipVisual(ClipVisualConfig()).eval()
        export_module(model, (torch.zeros(1, 3, 336, 336),), fp32, ["pixel_values"],
                      ["patch_features_ln_post", "patch_features_no_ln"], {"pixel_values": {0: "batch"}},
                      external_data=True)
    if not int8.exists():
        from export.quantize import quantize_dynamic_int8

        quantize_dynamic_int8(fp32, int8, per_channel=True, external_data=True)
    so = ort.SessionOptions()
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.intra_op_num_threads = physical_cores()
    x = np.random.default_rng(0).standard_normal((1, 3, 336, 336)).astype(np.float32)
    out: dict = {"threads": so.intra_op_num_threads}
    for name, path in (("fp32", fp32), ("int8", int8)):
        sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        out[f"{name}_ms_p50"] = p50_ms(lambda s=sess: s.run(["patch_features_ln_post"], {"pixel_values": x}),
                                       max(2, repeats // 4))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=12, help="timed runs per measurement (p50 reported)")
    ap.add_argument("--builds", default="tiny,demo", help="comma-separated presets to time (cached builds reused)")
    ap.add_argument("--skip-paper-clip", action="store_true", help="do not export/time the paper-size random CLIP")
    ap.add_argument("--no-export", action="store_true", help="skip builds that are not exported yet")
    args = ap.parse_args(argv)

    run = BenchRun.start()
    views = sim_views()
    result: dict = {"frame": "640x480 sim views"}
    result.update(bench_segmenter(views, args.repeats))
    result["builds"] = {}
    for preset in [p for p in args.builds.split(",") if p]:
        root = _build(preset, export_missing=not args.no_export)
        result["builds"][preset] = bench_build(root, views, args.repeats) if root else {"skipped": "not exported"}
    if not args.skip_paper_clip:
        result["paper_clip_random"] = bench_paper_clip(args.repeats)
    run.write(RESULTS, result, CODE_PATHS)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
