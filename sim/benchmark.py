"""Render-time benchmark of the sim (TinyRenderer on CPU): ms per frame at 640x480 and 320x240 for the full scene,
against a baseline measured in the same run (the same rooms with no objects), and the wall time of a 50-frame
scenario at 320x240, and what the depth stream before alignment costs (`wide_depth`: a decision frame at 640x480 and
a monitor frame at 160x120 read with and without it, wall and process time per frame, in the same run).
Run `python -m sim.benchmark`; writes bench/results/sim.json."""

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


def _read_cost(read, world: SimWorld, repeats: int) -> dict[str, float]:
    """Wall and process ms per `read()` (the world's pose moved between reads), p50 and p95."""
    y = world.layout.door_y_m
    read()  # warm-up
    wall, cpu = [], []
    for i in range(repeats):
        world.set_base_pose(1.0 + 0.4 * i % 3.5, y, 0.7 * i)
        t0, c0 = time.perf_counter(), time.process_time()
        read()
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return {"wall_p50_ms": float(np.median(wall)), "wall_p95_ms": float(np.percentile(wall, 95)),
            "cpu_p50_ms": float(np.median(cpu)), "cpu_p95_ms": float(np.percentile(cpu, 95)), "n": repeats}


def wide_depth_cost(repeats: int = 20, seed: int = 0) -> dict:
    """Frames with and without `extras["depth_unaligned"]`: the closed loop's decision frame (640x480) and the
    collision monitor's (`MonitorView`, 160x120), alternating the two per case so load hits both alike."""
    from sim.plugin import MonitorView

    out: dict = {}
    with SimWorld(seed=seed, width=640, height=480) as world:
        for name, make in (
            ("decision_640x480", lambda wide: SimFrameSource.from_pose_provider(world, lambda: world.base_pose,
                                                                                wide_depth=wide).read),
            ("monitor_160x120", lambda wide: MonitorView(world, lambda: world.base_pose, (0.0, 0.0, 0.0),
                                                         wide_depth=wide).read),
        ):
            case = {"colour_only": _read_cost(make(False), world, repeats),
                    "with_depth_stream": _read_cost(make(True), world, repeats)}
            case["cpu_ratio_p50"] = case["with_depth_stream"]["cpu_p50_ms"] / case["colour_only"]["cpu_p50_ms"]
            out[name] = case
    return out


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
    results["wide_depth"] = wide_depth_cost(repeats, seed)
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
