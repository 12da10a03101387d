"""Render-time benchmark of the sim (TinyRenderer on CPU): ms per frame at 640x480 and 320x240 for the full scene,
against a baseline measured in the same run (the same rooms with no objects), and the wall time of a 50-frame
scenario at 320x240. Run `python -m sim.benchmark`; writes bench/results/sim.json."""

from __future__ import annotations

import argparse
import json
import logging
import platform
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from sim.layout import make_layout
from sim.source import SimFrameSource
from sim.world import SimWorld

log = logging.getLogger(__name__)
OUT = Path(__file__).resolve().parents[1] / "bench" / "results" / "sim.json"


def _ms_per_frame(world: SimWorld, repeats: int) -> dict[str, float]:
    y = world.layout.door_y_m
    poses = [(1.0 + 0.4 * i % 3.5, y, 0.7 * i) for i in range(repeats)]
    world.set_base_pose(*poses[0])
    world.render()  # warm-up
    times = []
    for pose in poses:
        world.set_base_pose(*pose)
        t0 = time.perf_counter()
        world.render()
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": float(np.median(times)), "p90_ms": float(np.percentile(times, 90)), "n": repeats}


def run(repeats: int = 20, seed: int = 0) -> dict:
    """Measure and return the results dict."""
    results: dict = {"host": platform.node(), "python": platform.python_version(), "seed": seed, "cases": {}}
    empty = replace(make_layout(seed), objects=())
    for width, height in ((640, 480), (320, 240)):
        with (
            SimWorld(seed=seed, width=width, height=height) as full,
            SimWorld(seed=seed, width=width, height=height, layout=empty) as bare,
        ):
            case = {"scene": _ms_per_frame(full, repeats), "baseline_rooms_only": _ms_per_frame(bare, repeats)}
        case["objects_overhead_ratio"] = case["scene"]["median_ms"] / case["baseline_rooms_only"]["median_ms"]
        results["cases"][f"{width}x{height}"] = case
    t0 = time.perf_counter()
    with SimFrameSource("dynamic", seed=seed, width=320, height=240, num_frames=50) as src:
        n = sum(1 for _ in src)
    results["scenario_dynamic_50_frames_320x240_s"] = time.perf_counter() - t0
    results["scenario_frames"] = n
    return results


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=20, help="renders per case (default 20)")
    parser.add_argument("--out", type=Path, default=OUT, help=f"results JSON (default {OUT})")
    args = parser.parse_args()
    results = run(args.repeats)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2))
    log.info("wrote %s", args.out)
    print(json.dumps(results, indent=2))  # noqa: T201 - a benchmark's report
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
