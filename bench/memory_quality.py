"""Memory quality on held-out sim seeds (issue 18) -> bench/results/memory_quality.json.

For each held-out seed (`sim.scenarios.HELDOUT_SEEDS`, never used to tune the segmenter) and each scenario (static;
dynamic: one object removed, one moved while the robot is away), the tiny build's CLIP features and the weight-free
segmenter's segments are computed once per frame; the memory is then built four times from the same inputs: both
compat profiles x ground-truth masks / the segmenter, and once more per profile with GT masks under the Scout Mini
file's density bound (`PROFILE/gt+density`). Metrics (runtime/memory/evaluation.py): purity_weighted,
coverage, instances_per_object, background_share, removed_points_after_revisit (goal 0), new_place_instance_found
(goal true); and the segmenter's mean best-match IoU on the held-out frames (goal >= 0.75), with the share of small
objects (2-5 % of the image) it finds (best IoU >= 0.5). The tiny build's default profile is marked.

    .venv/bin/python -m bench.memory_quality [--seeds 5 6 7] [--frames 40]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from bench.common import BenchRun

CODE_PATHS = ("bench/memory_quality.py", "runtime/memory", "runtime/perception", "runtime/geometry",
              "runtime/compat.py", "runtime/config/robots/scout_mini_d435i.toml", "sim")

OUT = Path(__file__).resolve().parent / "results" / "memory_quality.json"
# re-encodings see at most this many member points (evenly strided): big structure instances would otherwise cost
# O(n^2) attention per merge; it changes instance features only, not where points are or what culling removes
ENCODE_CAP = 256
METRICS = ("purity_weighted", "coverage", "instances_per_object", "background_share", "flagged_background_share",
           "removed_points_after_revisit", "new_place_instance_found")


def _frames(seed: int, scenario: str, n: int) -> list:
    from sim.source import SimFrameSource

    src = SimFrameSource(scenario, seed=seed, width=320, height=240, num_frames=n)
    try:
        return list(src)
    finally:
        src.close()


def segmenter_scores(frames: list) -> dict:
    """Best-match IoU of the weight-free segmenter (full resolution) against the GT masks, objects > 2 %."""
    from runtime.perception.segmenter import best_match_iou, segment_image

    ious, small = [], []
    for f in frames:
        labels = segment_image(f.rgb, f.depth_m, K=f.K)
        mask = np.asarray(f.instance_mask)
        for oid, iou in best_match_iou(labels, mask).items():
            ious.append(iou)
            if (mask == oid).mean() <= 0.05:
                small.append(iou >= 0.5)
    return {"ious": ious, "small_found": small}


def _density_config(build):
    """The comparison runs' config: the Scout Mini file's density bound, the same encoding cap as the others."""
    import dataclasses

    from runtime.config.robot import load_robot_config
    from runtime.memory import MemoryConfig

    scout = load_robot_config("scout_mini_d435i").memory
    return dataclasses.replace(MemoryConfig(feature_dim=build.feature_dim, max_points_per_encoding=ENCODE_CAP),
                               max_points_per_voxel=scout.max_points_per_voxel, density_voxel_m=scout.density_voxel_m)


def run_seed(seed: int, scenario: str, n: int, build, sessions, nets) -> dict:
    from runtime.compat import get_compat
    from runtime.memory import MemoryConfig
    from runtime.memory.eval_run import run_and_score
    from runtime.memory.evaluation import SceneTruth
    from runtime.perception.gt_masks import gt_segments
    from runtime.perception.stage import Perception
    from sim.scenarios import scene_truth

    frames = _frames(seed, scenario, n)
    truth = SceneTruth.from_json(scene_truth(seed, scenario, n), f"sim seed {seed} {scenario}")
    feats, auto = [], []
    with Perception(sessions, get_compat("paper")) as perception:  # same CLIP output in both profiles (ln_post)
        for f in frames:
            r = perception(f)
            feats.append(r.patch_features)
            auto.append(r.segments)
    gt = [gt_segments(f) for f in frames]
    out: dict = {"frames": len(frames), "runs": {}}
    for profile in ("paper", "reference"):
        for masks, segs in (("gt", gt), ("segmenter", auto)):
            t0 = time.perf_counter()
            rep, _ = run_and_score(frames, feats, segs, nets, get_compat(profile), truth,
                                   MemoryConfig(feature_dim=build.feature_dim, max_points_per_encoding=ENCODE_CAP))
            rep["seconds"] = round(time.perf_counter() - t0, 2)
            out["runs"][f"{profile}/{masks}"] = rep
        # the same GT-mask run under the Scout file's density bound: what the lifelong bound costs an episode
        rep, _ = run_and_score(frames, feats, gt, nets, get_compat(profile), truth, _density_config(build))
        out["runs"][f"{profile}/gt+density"] = rep
    out["segmenter"] = segmenter_scores(frames)
    return out


def _mean(values: list) -> float | None:
    vals = [float(v) for v in values if v is not None and not isinstance(v, bool)]
    return round(float(np.mean(vals)), 4) if vals else None


def summarise(per: dict, default_profile: str) -> dict:
    """Per profile/masks: means over seeds (static and dynamic separately and together); goals checked."""
    table: dict = {}
    keys = sorted({k for r in per.values() for k in r["runs"]})
    for key in keys:
        row: dict = {}
        for scen in ("static", "dynamic"):
            runs = [r["runs"][key] for name, r in per.items() if name.endswith(scen)]
            row[scen] = {m: _mean([x.get(m) for x in runs]) for m in METRICS[:5]}
            if scen == "dynamic":
                seen = [x.get("removed_points_seen_after_revisit") for x in runs]
                row[scen]["removed_points_seen_after_revisit"] = seen
                row[scen]["removed_points_never_seen_again"] = [x.get("removed_points_never_seen_again")
                                                                 for x in runs]
                rem = [x.get("removed_points_after_revisit") for x in runs]
                row[scen]["removed_points_after_revisit"] = rem
                row[scen]["removed_points_after_revisit_max"] = max((v for v in rem if v is not None), default=None)
                found = [x.get("new_place_instance_found") for x in runs]
                row[scen]["new_place_instance_found"] = found
                row[scen]["new_place_instance_found_all"] = all(bool(v) for v in found) if found else None
        table[key] = row
    ious = [i for r in per.values() for i in r["segmenter"]["ious"]]
    small = [s for r in per.values() for s in r["segmenter"]["small_found"]]
    seg = {"segmenter_iou_heldout": _mean(ious), "objects": len(ious),
           "small_objects_found_share": _mean([float(s) for s in small]), "small_objects": len(small)}
    d = table.get(f"{default_profile}/gt", {}).get("dynamic", {})
    goals = {
        "removed_points_after_revisit == 0 (default profile, GT masks)": d.get("removed_points_after_revisit_max") == 0,
        "new_place_instance_found (default profile, GT masks)": bool(d.get("new_place_instance_found_all")),
        "segmenter_iou_heldout >= 0.75": (seg["segmenter_iou_heldout"] or 0) >= 0.75,
    }
    return {"by_profile_and_masks": table, "segmenter": seg, "goals": goals}


def main(argv: list[str] | None = None) -> int:
    from runtime.artifacts.manifest import BuildError, load_build
    from runtime.artifacts.sessions import SessionFactory
    from runtime.memory.onnx_networks import OnnxMemoryNetworks
    from sim.scenarios import HELDOUT_SEEDS, TUNING_SEEDS
    from tools.build_cache import CACHE_DIR

    run = BenchRun.start()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(HELDOUT_SEEDS))
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    t0 = time.time()
    try:  # the cached build without importing the export stage (torch) when it is there and verifies
        build = load_build(CACHE_DIR / "tiny-fp32")
    except BuildError:
        from tools.build_cache import cached_build

        build = load_build(cached_build("tiny", "fp32"))
    sessions = SessionFactory(build)
    nets = OnnxMemoryNetworks.from_build(build, sessions)
    per = {}
    for seed in args.seeds:
        for scen in ("static", "dynamic"):
            per[f"seed{seed}/{scen}"] = run_seed(seed, scen, args.frames, build, sessions, nets)
            print(f"seed {seed} {scen}: " + ", ".join(
                f"{k} purity {v['purity_weighted']} cov {v['coverage']}" for k, v in per[f"seed{seed}/{scen}"]
                ["runs"].items()), flush=True)
    tuning = {"ious": [], "small_found": []}
    for seed in TUNING_SEEDS:  # the same measure on the seeds the thresholds were tuned on, for comparison
        for scen in ("static", "dynamic"):
            sc = segmenter_scores(_frames(seed, scen, args.frames))
            tuning["ious"] += sc["ious"]
            tuning["small_found"] += sc["small_found"]
    results = {
        "build": {"preset": build.preset, "weights_source": build.weights_source, "default_profile": build.compat},
        "seeds_heldout": args.seeds, "seeds_tuning": list(TUNING_SEEDS), "max_points_per_encoding": ENCODE_CAP,
        "density_bound": {k: getattr(_density_config(build), k) for k in ("max_points_per_voxel", "density_voxel_m")},
        "frames_per_scenario": args.frames, "image": [320, 240],
        "seconds": round(time.time() - t0, 1),
        **summarise(per, build.compat),
        "segmenter_tuning_seeds": {"segmenter_iou": _mean(tuning["ious"]), "objects": len(tuning["ious"]),
                                   "small_objects_found_share": _mean([float(x) for x in tuning["small_found"]])},
        "per_seed": {k: {"runs": v["runs"], "frames": v["frames"]} for k, v in per.items()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    run.write(args.out, results, CODE_PATHS)
    print(json.dumps({k: results[k] for k in ("segmenter", "goals", "seconds")}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
