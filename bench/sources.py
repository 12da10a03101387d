"""Benchmark of the recording readers: a ROS 2 bag against the project's own MCAP, the same frames both sides.

Run: `.venv/bin/python -m bench.sources` (or `make bench-sources`) -> bench/results/sources.json.
The sim renders 640x480 frames with known poses; they are written once as the project's MCAP (`McapWriter`, zstd
chunks) and as rosbags-written bags laid out as realsense-ros 4.x and a diff-drive controller publish them
(tests/bag_fixtures.py): aligned depth in MCAP and in sqlite3 storage, and (for scale, no goal) JPEG colour with
depth registered to colour by runtime.frames.align. Each pass times every `read()` (decode, pairing,
pose lookup) after the file is open; passes alternate between the readers so load from other processes falls on
both. The goal is the issue's: the bag adds at most 5 ms per frame (p50) over the own MCAP. CPU time per frame is
reported beside wall time.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from bench.common import BenchRun, summary_ms

CODE_PATHS = ("bench/sources.py", "runtime/sources/ros_bag.py", "runtime/sources/bag_decode.py",
              "runtime/sources/bag_tf.py", "runtime/sources/bag_topics.py", "runtime/sources/mcap_recording.py",
              "runtime/sources/ros_views.py", "runtime/frames/align.py")
GOAL_EXTRA_MS_P50 = 5.0


def _frames(n: int, width: int, height: int):
    from sim.source import SimFrameSource
    from tests.bag_fixtures import shifted

    src = SimFrameSource("static", width=width, height=height, num_frames=max(n, 14))
    return shifted([src.read() for _ in range(n)]), src.T_base_cam


def _pass(path: Path) -> tuple[list[float], list[float]]:
    from runtime.errors import EndOfStream
    from runtime.sources.open import open_recording

    wall, cpu = [], []
    with open_recording(path) as source:
        while True:
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                source.read()
            except EndOfStream:
                return wall, cpu
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)


def recorder_views(root: Path, frames: list, T_base_cam, points: int = 100_000, steps: int = 30) -> dict:
    """What the run recorder's ROS views add to a step: tf + action each step, the memory cloud + markers of a
    `points`-point map (50 instances, 200 zones) on the steps that write it (every 10th)."""
    import numpy as np

    from runtime.loop.viz import MemoryView
    from runtime.sources.mcap_recording import McapWriter
    from runtime.sources.ros_views import CLOUD_TOPIC, MARKERS_TOPIC, RosViews

    rng = np.random.default_rng(0)
    ids = rng.integers(-1, 50, points)
    view = MemoryView(rng.uniform(-5, 5, (points, 3)).astype(np.float32), rng.integers(0, 255, (points, 3), np.uint8),
                      ids, rng.uniform(-5, 5, (200, 3)).astype(np.float32), np.full((200, 3), 0.25, np.float32))
    step_s, memory_s = [], []
    with McapWriter(root / "views.mcap", T_base_cam=T_base_cam) as w:
        views = RosViews(w)
        for i in range(steps):
            f = frames[i % len(frames)]
            t0 = time.perf_counter()
            views.step(i, f, None, "move forward 2 steps.")  # no memory object: tf, tf_static, action only
            step_s.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            ns = int(f.stamp_s * 1e9) + i
            views._put(CLOUD_TOPIC, views.cloud(ns, view.points, view.colours_rgb, view.instance_ids), ns)
            views._put(MARKERS_TOPIC, views.markers(ns, view), ns)
            memory_s.append(time.perf_counter() - t0)
    every = RosViews(None).memory_every_steps
    mem = summary_ms(memory_s)
    return {"tf_action_ms": summary_ms(step_s), f"memory_{points}_points_ms": mem, "memory_every_steps": every,
            "mean_per_step_ms": summary_ms(step_s)["p50"] + mem["p50"] / every}


def registration(frames: list, passes: int) -> dict:
    """`align_depth_to_color` alone, as the unaligned bag's reader calls it: each frame's depth registered from the
    bag fixture's depth camera (same intrinsics, 15 mm aside) to colour, wall and CPU time per call."""
    import numpy as np

    from runtime.frames.align import align_depth_to_color
    from runtime.frames.depth_units import depth_m_to_raw
    from tests.bag_fixtures import T_FRAME_OPTICAL, T_LINK_COLOUR

    T_colour_depth = np.linalg.inv(T_LINK_COLOUR @ T_FRAME_OPTICAL) @ T_FRAME_OPTICAL
    raws = [depth_m_to_raw(f.depth_m, 0.001) for f in frames]
    wall, cpu = [], []
    for _ in range(passes):
        for f, raw in zip(frames, raws, strict=True):
            h, w = raw.shape
            t0, c0 = time.perf_counter(), time.process_time()
            align_depth_to_color(raw, f.K, f.K, (w, h), T_colour_depth, 0.001)
            wall.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    return {"wall_ms": summary_ms(wall), "cpu_ms": summary_ms(cpu)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30, help="frames per recording (default %(default)s)")
    ap.add_argument("--passes", type=int, default=5, help="timed passes over each recording (default %(default)s)")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--out", type=str, default="sources", help="result name or .json path (default %(default)s)")
    args = ap.parse_args(argv)
    from runtime.sources.mcap_recording import McapWriter
    from tests.bag_fixtures import write_bag

    frames, T_base_cam = _frames(args.frames, args.width, args.height)
    run = BenchRun.start()
    with tempfile.TemporaryDirectory(prefix="bench-sources-") as tmp:
        root = Path(tmp)
        paths = {"own_mcap": root / "own.mcap"}
        with McapWriter(paths["own_mcap"], T_base_cam=T_base_cam) as w:
            for f in frames:
                w.write_frame(f)
        paths["bag_mcap"] = write_bag(root / "bag_mcap", frames, T_base_cam, "aligned", "mcap")
        paths["bag_sqlite3"] = write_bag(root / "bag_sqlite3", frames, T_base_cam, "aligned", "sqlite3")
        paths["bag_unaligned_jpeg"] = write_bag(root / "bag_unaligned", frames, T_base_cam, "unaligned", "mcap")
        walls: dict[str, list[float]] = {k: [] for k in paths}
        cpus: dict[str, list[float]] = {k: [] for k in paths}
        for name in ("own_mcap", "bag_mcap", "bag_sqlite3"):  # one untimed pass each: file cache and imports
            _pass(paths[name])
        for _ in range(args.passes):
            for name, path in paths.items():
                w_, c_ = _pass(path)
                assert len(w_) == len(frames), (name, len(w_))
                walls[name] += w_
                cpus[name] += c_
        views = recorder_views(root, frames, T_base_cam)
    register = registration(frames, args.passes)
    res: dict = {"frames": len(frames), "passes": args.passes, "resolution": [args.width, args.height],
                 "read_ms": {k: summary_ms(v) for k, v in walls.items()},
                 "read_cpu_ms": {k: summary_ms(v) for k, v in cpus.items()}}
    own = res["read_ms"]["own_mcap"]
    res["bag_extra_ms"] = {k: {q: res["read_ms"][k][q] - own[q] for q in ("p50", "p95")}
                           for k in ("bag_mcap", "bag_sqlite3")}
    res["bag_extra_cpu_ms_p50"] = {k: res["read_cpu_ms"][k]["p50"] - res["read_cpu_ms"]["own_mcap"]["p50"]
                                   for k in ("bag_mcap", "bag_sqlite3")}
    res["recorder_ros_views"] = views
    res["register_depth_to_colour"] = register
    res["goals"] = {"bag_extra_ms_p50": GOAL_EXTRA_MS_P50,
                    "met": all(v["p50"] <= GOAL_EXTRA_MS_P50 for v in res["bag_extra_ms"].values())}
    run.write(args.out, res, CODE_PATHS, extra_versions=("rosbags", "mcap"))
    print(json.dumps({k: res[k] for k in ("read_ms", "read_cpu_ms", "bag_extra_ms", "bag_extra_cpu_ms_p50",
                                           "recorder_ros_views", "register_depth_to_colour", "goals")}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
