"""Perception benchmark -> bench/results/perception.json.

Per-component p50 latency (pre-processing, memory CLIP, LLaVA vision tower, weight-free segmenter, whole stage) for
the tiny and demo builds; a paper-size random-weight CLIP ViT-L/14@336 at fp32 and int8 (per-channel dynamic);
the weight-free segmenter's mean best-match IoU per scene family and seed set (tuning vs held-out) beside the
methods it is compared with (bench/segmentation.py; FastSAM where --fastsam-onnx gives a file), and its CPU ms
p50/p95 (one OpenCV thread); and the time the
overlapped stage saves over running CLIP and the segmenter back to back, measured in the same run on the same frames.

    .venv/bin/python -m bench.perception [--skip-paper-clip] [--repeats N] [--builds tiny,demo]
        [--fastsam-onnx PATH] [--segmenter-only]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from bench.common import BenchRun, p50_ms

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results" / "perception.json"
# the exported graphs are timed too, so the export code and the model definitions count
CODE_PATHS = ("bench/perception.py", "bench/segmentation.py", "sim/looks.py", "sim/layout.py", "runtime/perception",
              "runtime/geometry", "runtime/artifacts", "export", "models")
CACHE = REPO / "build" / "bench-cache"


def sim_views() -> dict[str, dict[int, list]]:
    """{family: {seed: views}} for every seed of both families' tuning and held-out sets (bench/segmentation.py)."""
    from bench.segmentation import seed_sets, views_of

    return {fam: {s: views_of(fam, s) for seeds in sets.values() for s in seeds} for fam, sets in seed_sets().items()}


def bench_segmenter(views: dict[str, dict[int, list]], repeats: int, fastsam_onnx: str | None) -> dict:
    """Mean best-match IoU per method, family and seed set (mean and per seed) and CPU ms per 640x480 frame (one
    OpenCV thread; CPU time, since wall time on a shared machine measures the other processes too)."""
    from bench.segmentation import fastsam_method, method_table, quality_table, seed_sets

    sets = seed_sets()
    cv2.setNumThreads(1)
    methods = method_table()
    methods["fastsam"] = fastsam_method(fastsam_onnx) if fastsam_onnx else "not given (--fastsam-onnx PATH)"
    table = quality_table(methods, views, sets)
    from runtime.perception.segmenter import segment_image

    cpu_ms, wall_ms = [], []
    for fam in views.values():
        for vs in fam.values():
            for rgb, depth, _, K in vs:
                for _ in range(max(1, repeats // 4)):
                    t0, w0 = time.process_time(), time.perf_counter()
                    segment_image(rgb, depth, K=K)
                    cpu_ms.append(1e3 * (time.process_time() - t0))
                    wall_ms.append(1e3 * (time.perf_counter() - w0))
    cv2.setNumThreads(0)
    ours = table["depth_color"]
    held = {fam: ours[fam]["heldout"]["mean"] for fam in sets}
    n_held = {fam: ours[fam]["heldout"]["objects"] for fam in sets}
    out = {
        "segmenter_methods": table,
        "segmenter_seed_sets": {fam: {k: list(v) for k, v in s.items()} for fam, s in sets.items()},
        "segmenter_iou_heldout_mean": round(sum(held[f] * n_held[f] for f in sets) / max(sum(n_held.values()), 1), 4),
        "segmenter_iou_heldout_min_family": round(min(held.values()), 4),
        **{f"segmenter_iou_heldout_{fam}": held[fam] for fam in sets},
        "segmenter_cpu_ms_p50": round(float(np.percentile(cpu_ms, 50)), 2),
        "segmenter_cpu_ms_p95": round(float(np.percentile(cpu_ms, 95)), 2),
        "segmenter_wall_ms_p50": round(float(np.percentile(wall_ms, 50)), 2),
        "segmenter_wall_ms_p95": round(float(np.percentile(wall_ms, 95)), 2),
        "segmenter_frames": sum(len(vs) for fam in views.values() for vs in fam.values()),
        "segmenter_threads": 1,
    }
    out["goals"] = {
        "segmenter_iou_heldout_mean": {"goal": ">= 0.75", "met": out["segmenter_iou_heldout_mean"] >= 0.75},
        "segmenter_iou_heldout_min_family": {"goal": ">= 0.72",
                                             "met": out["segmenter_iou_heldout_min_family"] >= 0.72},
        "segmenter_cpu_ms_p50": {"goal": "<= 15 ms (640x480, one core)", "met": out["segmenter_cpu_ms_p50"] <= 15},
    }
    return out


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
    ap.add_argument("--fastsam-onnx", default=None, help="a FastSAM ONNX file to score beside the segmenter")
    ap.add_argument("--segmenter-only", action="store_true", help="only the segmenter figures (no builds, no CLIP)")
    args = ap.parse_args(argv)

    run = BenchRun.start()
    if args.fastsam_onnx and not Path(args.fastsam_onnx).is_file():
        ap.error(f"--fastsam-onnx {args.fastsam_onnx}: no such file; give a FastSAM ONNX export or leave the flag out")
    by_family = sim_views()
    views = [v for fam in by_family.values() for vs in fam.values() for v in vs]
    result: dict = {"frame": "640x480 sim views"}
    result.update(bench_segmenter(by_family, args.repeats, args.fastsam_onnx))
    result["builds"] = {}
    if args.segmenter_only:
        args.builds, args.skip_paper_clip = "", True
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
