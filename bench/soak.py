"""Soak: 10,000 frames of lifelong memory on the tiny build with the Scout Mini file's `[memory]` bounds.

The static and dynamic fixtures are replayed in a loop, lap after lap, each lap under a bounded pose drift (the
room seen again slightly displaced and turned, as odometry drifts), so the memory keeps culling, merging, evicting
and re-encoding. Perception runs once per fixture frame (its outputs are cached): what is soaked is the memory and
its ONNX networks, not CLIP. Every `--save-every` frames the map is saved atomically (no temporary file may remain).

Update times, paired (`update_ms_p99`, the goal: last/first <= 1.2). The soak's first and last 1,000 frames are
minutes apart, and this VM's speed drifts by up to 2x between minutes, so an in-time ratio measures the machine as
much as the memory. After the soak (or its time limit) a fresh `Memory` (the lived one's networks and sessions,
profile and config, `warm_up()` as at start) replays frames 0..999 exactly as they were fed (same fixture frames,
lap drift and stamps) while the lived memory goes on for 1,000 more frames (N..N+999, its laps and stamps
continuing), interleaved frame by frame with the one that goes first alternating (bench/memory.py `run_interleaved`):
both windows are timed in the same seconds. `update_ms_paired.replay_check` confirms the replay rebuilt the first
window's map (counts and digests of points and instances). Interleaving costs each update the other map's cache
pollution (two maps and two sets of scratch share the caches, the lived one's much larger), on both windows alike
since the order alternates: paired times sit a little above a lone memory's, the ratio is what is compared. The ORT
sessions, and their arenas, are shared and already grown by the soak in both windows. In `soak_capped` the paired
first window is also frames 0..999 of a fresh map: it fills the 20,000-point bound at the same frame (~350) and
evicts for the rest of the window, the same phase as the soak's own first window; `rss_mb_after_cap` stays in time.

Recorded beside it, labelled: `update_ms_p99_sequential` and `update_ms_sequential` (the soak's own first/last 1,000
frames, p50/p95/p99, in time), and per window (paired and sequential) `stage_ms`, each stage's p50/p99 from
`UpdateStats.stage_ms`, so a slower window is told by stage. RSS (`rss_mb`, goal last/first <= 1.1) stays the in-time
comparison: it does not drift with speed. Also open file descriptors first/last, points/instances/zones over time,
the saves, provenance. The Scout file's bounds include the density bound (8 points per 0.25 m cube), which keeps
the map of a room seen again and again at a steady size. Writes bench/results/soak.json and soak.png.
`make bench-soak-capped` (`--max-points 20000 --no-density-bound`, written to soak_capped.json) soaks the other
bound alone: the map reaches 20,000 points early and then lives on oldest-first eviction; `rss_mb_after_cap`
compares the 1,000 frames after the bound was reached with the last.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import math
import os
import tempfile
import time
from collections import deque
from pathlib import Path

import numpy as np

from bench.common import BenchRun, cpu_snapshot, others_share
from bench.soak_paired import paired_windows, ratio_p99, stage_breakdown, state, stats_ms, timed_update

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "bench" / "results"
WINDOW = 1000
CODE_PATHS = ("bench/soak.py", "bench/soak_paired.py", "runtime/memory", "runtime/geometry", "runtime/frames",
              "runtime/sources", "runtime/poses", "runtime/perception", "runtime/config")


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def _drift(lap: int) -> np.ndarray:
    """A bounded drift of the world for one lap: up to 0.25 m and 3 degrees, changing every lap."""
    dx, dy = 0.25 * math.sin(lap / 7.0), 0.25 * math.sin(lap / 11.0 + 1.0)
    yaw = math.radians(3.0) * math.sin(lap / 5.0)
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[:2, 3] = dx, dy
    return T


def _map_mb(memory) -> float:
    """Bytes the map's own data holds: the store's touched slots and its age list, the voxel index, the instance
    and zone tables. RSS minus this is the process around the map (runtime, ORT, allocator)."""
    store = memory.store
    total = store.nbytes_per_slot() * store.high_water + sum(b.nbytes for _, b in store.batches)
    total += sum(b.slots.nbytes + b.positions.nbytes for b in memory.index.buckets.values())
    for table in (memory.instances, memory.zones):
        total += table.features.nbytes + table.positions.nbytes
    return total / 1e6


def _fixture_frames(perception) -> list[tuple]:
    from runtime.sources.tum import TumFolder

    out = []
    for name in ("static", "dynamic"):
        src = TumFolder(REPO / "tests" / "data" / name)
        for i in range(len(src)):
            frame = src.frame(i)
            result = perception(frame)
            out.append((name, frame, result.patch_features, result.segments))
    return out


def _window(values: list, first: bool, window: int = WINDOW) -> list:
    return values[:window] if first else values[-window:]


def _soak_frame(fixtures: list[tuple], k: int, stamp_s: float) -> tuple:
    """Soak frame k: fixture frame k mod lap under lap k // lap's drift, at `stamp_s`; (frame, features, segments)."""
    lap, j = divmod(k, len(fixtures))
    _, base, feats, segs = fixtures[j]
    frame = copy.copy(base)
    frame.T_world_cam = _drift(lap) @ base.T_world_cam
    frame.T_world_base = None
    frame.stamp_s = stamp_s
    frame.index = k
    return frame, feats, segs


def run(frames: int, save_every: int, time_limit_s: float, max_points: int | None = None,
        density_bound: bool = True, window: int = WINDOW) -> dict:
    from runtime.artifacts.manifest import load_build
    from runtime.artifacts.sessions import SessionFactory
    from runtime.compat import get_compat
    from runtime.config.robot import load_robot_config
    from runtime.memory.memory import Memory
    from runtime.memory.onnx_networks import OnnxMemoryNetworks
    from runtime.perception.stage import Perception
    from tools.build_cache import cached_build

    build = load_build(cached_build("tiny"))
    profile = get_compat(build.compat)
    sessions = SessionFactory(build)
    robot = load_robot_config("scout_mini_d435i")
    config = robot.memory.memory_config(build.feature_dim)
    if max_points is not None:  # a bound the map reaches early: the windows then compare a full map with a full map
        config = dataclasses.replace(config, max_points=max_points)
    if not density_bound:  # the max_points bound alone (bench-soak-capped)
        config = dataclasses.replace(config, max_points_per_voxel=None)
    memory = Memory(OnnxMemoryNetworks.from_build(build, sessions), profile, config)
    memory.warm_up()  # as the runtime does at start (runtime/loop/app.py)
    with Perception(sessions, profile, overlap=False) as perception:
        fixtures = _fixture_frames(perception)
    update_ms: list[float] = []
    first_stages: list[dict] = []  # per-stage times of the first window, and of the last (a bounded deque: the
    last_stages: deque[dict] = deque(maxlen=window)  # soak's own bookkeeping must not grow with the frames)
    first_state: dict | None = None
    rss: list[float] = []
    fds: list[int] = []
    series: list[dict] = []
    saves: list[dict] = []
    stamps: list[float] = []
    start = cpu_snapshot()
    t_start = time.perf_counter()
    stamp = 0.0
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        target = Path(tmp) / "map.d3m"
        for k in range(frames):
            stamp += 0.1
            stamps.append(stamp)
            ms, st = timed_update(memory, *_soak_frame(fixtures, k, stamp))
            update_ms.append(ms)
            (first_stages if k < window else last_stages).append(st)
            if k == window - 1:
                first_state = state(memory)
            rss.append(_rss_mb())
            fds.append(_open_fds())
            if k % 50 == 0 or k == frames - 1:
                series.append({"frame": k, "points": memory.store.n_alive, "instances": len(memory.instances),
                               "zones": len(memory.zones), "rss_mb": round(rss[-1], 1),
                               "map_mb": round(_map_mb(memory), 1)})
            if save_every and (k + 1) % save_every == 0:
                t0 = time.perf_counter()
                memory.save(target)
                saves.append({"frame": k + 1, "save_ms": (time.perf_counter() - t0) * 1e3,
                              "bytes": target.stat().st_size,
                              "temps_left": len([p for p in Path(tmp).iterdir() if p.name != "map.d3m"])})
            if time.perf_counter() - t_start > time_limit_s:
                print(f"time limit {time_limit_s:.0f} s reached after {k + 1} frames", flush=True)
                break
            if (k + 1) % 1000 == 0:
                print(f"{k + 1} frames: {memory.store.n_alive} points, {len(memory.instances)} instances, "
                      f"rss {rss[-1]:.0f} MB, update p99 (last 1k) {np.percentile(update_ms[-1000:], 99):.1f} ms "
                      f"[{time.perf_counter() - t_start:.0f} s]", flush=True)
    wall_s = time.perf_counter() - t_start
    others = others_share(start)
    if first_state is None:  # fewer frames than a window: the first window is all of them
        first_state = state(memory)
    if len(update_ms) <= window:  # the windows overlap: the last window's stages are the first's
        last_stages = deque(first_stages, maxlen=window)

    def fresh_memory() -> Memory:
        fresh = Memory(memory.networks, memory.compat, memory.config)
        fresh.warm_up()
        return fresh

    print(f"paired replay: frames 0..{min(window, len(update_ms)) - 1} in a fresh memory beside "
          f"{len(update_ms)}.. of the lived one", flush=True)
    paired = paired_windows(memory, fresh_memory, lambda k, s: _soak_frame(fixtures, k, s), stamps, window,
                            first_state)
    done = len(update_ms)
    first_u, last_u = stats_ms(_window(update_ms, True, window)), stats_ms(_window(update_ms, False, window))
    rss_first, rss_last = float(np.mean(_window(rss, True, window))), float(np.mean(_window(rss, False, window)))
    return {
        "frames": done,
        "frames_requested": frames,
        "window_frames": window,
        "fixture_frames_per_lap": len(fixtures),
        "bounds": {"max_points": config.max_points, "max_points_per_encoding": config.max_points_per_encoding,
                   "max_points_per_voxel": config.max_points_per_voxel, "density_voxel_m": config.density_voxel_m},
        "rss_mb": {"first_1k": round(rss_first, 1), "last_1k": round(rss_last, 1),
                   "ratio": round(rss_last / rss_first, 3)},
        "rss_minus_map_mb": _minus_map(series, done, window),
        "update_ms_p99": paired["p99"],
        "update_ms_paired": {k: v for k, v in paired.items() if k != "p99"},
        "update_ms_p99_sequential": ratio_p99(first_u, last_u),
        "update_ms_sequential": {"first_1k": first_u, "last_1k": last_u,
                                 "stage_ms": {"first_1k": stage_breakdown(first_stages),
                                              "last_1k": stage_breakdown(list(last_stages))}},
        "open_fds": {"first": fds[0], "last": fds[-1], "max": max(fds)},
        "series": series,
        "saves": saves,
        "others_cpu_share": round(others, 3),
        "wall_s": round(wall_s, 1),
        "_update_ms": update_ms,
        "_rss": rss,
    }


def _minus_map(series: list[dict], frames: int, window: int = WINDOW) -> dict:
    """RSS minus the map's own bytes (`_map_mb`), first vs last 1,000 frames from the 50-frame samples: what grows
    besides the map itself (a leak, the allocator, ORT's caches)."""
    first = [r["rss_mb"] - r["map_mb"] for r in series if r["frame"] < window]
    last = [r["rss_mb"] - r["map_mb"] for r in series if r["frame"] >= frames - window]
    f, la = float(np.mean(first)), float(np.mean(last))
    return {"first_1k": round(f, 1), "last_1k": round(la, 1), "ratio": round(la / f, 3)}


def after_cap(series: list[dict], cap: int | None, update_ms: list[float]) -> dict | None:
    """RSS and update p99 once the map is full: the 1,000 frames after `points` first reaches 99% of `max_points`
    against the last 1,000 (RSS from the 50-frame samples). The first 1,000 frames of a soak include the map's growth
    to its bound. Both in time (sequential): the update p99 here is minutes apart and moves with the VM."""
    if not cap:
        return None
    full = next((r["frame"] for r in series if r["points"] >= 0.99 * cap), None)
    if full is None:
        return None
    first = [r["rss_mb"] for r in series if full <= r["frame"] < full + WINDOW]
    last = [r["rss_mb"] for r in series if r["frame"] >= series[-1]["frame"] - WINDOW]
    if not first or series[-1]["frame"] - full < 2 * WINDOW:
        return None
    p99_first = float(np.percentile(update_ms[full : full + WINDOW], 99))
    p99_last = float(np.percentile(update_ms[-WINDOW:], 99))
    return {"cap_reached_at_frame": full, "first_1k_after_cap": round(float(np.mean(first)), 1),
            "last_1k": round(float(np.mean(last)), 1), "ratio": round(float(np.mean(last) / np.mean(first)), 3),
            "update_ms_p99_sequential": {"first_1k_after_cap": round(p99_first, 2), "last_1k": round(p99_last, 2),
                                         "ratio": round(p99_last / p99_first, 3)}}


def plot(res: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    frames = np.arange(len(res["_update_ms"]))
    axes[0].plot(frames, res["_rss"], lw=0.8)
    axes[0].set_ylabel("RSS MB")
    ms = np.asarray(res["_update_ms"])
    k = 100
    if len(ms) >= k:
        roll = np.array([np.percentile(ms[max(0, i - k):i + 1], 99) for i in range(0, len(ms), 20)])
        axes[1].plot(frames[::20], roll, lw=0.8, label="p99 over 100 frames")
    axes[1].plot(frames, ms, lw=0.2, alpha=0.4, label="per frame")
    axes[1].set_ylabel("update ms")
    axes[1].legend(loc="upper right", fontsize=7)
    s = res["series"]
    axes[2].plot([r["frame"] for r in s], [r["points"] for r in s], label="points")
    ax2 = axes[2].twinx()
    ax2.plot([r["frame"] for r in s], [r["instances"] for r in s], color="tab:orange", label="instances")
    axes[2].set_ylabel("points")
    ax2.set_ylabel("instances")
    axes[2].set_xlabel("frame")
    b = res["bounds"]
    fig.suptitle(f"soak: {res['frames']} frames, tiny build, max_points {b['max_points']}, "
                 f"max_points_per_voxel {b['max_points_per_voxel']} ({b['density_voxel_m']} m)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=110)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10_000)
    ap.add_argument("--save-every", type=int, default=2000, help="save the map atomically every N frames (0: never)")
    ap.add_argument("--time-limit-s", type=float, default=3000.0,
                    help="stop early (and record the real frame count) after this long")
    ap.add_argument("--max-points", type=int, default=None,
                    help="memory bound instead of the Scout file's 500,000 (a bound the map reaches early)")
    ap.add_argument("--no-density-bound", action="store_true",
                    help="drop the Scout file's max_points_per_voxel (soak the max_points bound alone)")
    ap.add_argument("--window", type=int, default=WINDOW,
                    help="frames in each compared window (first, last, and the paired replay)")
    ap.add_argument("--out", type=Path, default=RESULTS / "soak.json")
    args = ap.parse_args(argv)
    bench_run = BenchRun.start()
    if args.max_points is not None and args.max_points < 576:
        raise SystemExit("bench-soak: --max-points must be at least one frame of cells (576)")
    if args.window < 1:
        raise SystemExit("bench-soak: --window must be at least 1 frame")
    res = run(args.frames, args.save_every, args.time_limit_s, args.max_points, not args.no_density_bound,
              args.window)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    plot(res, args.out.with_suffix(".png"))
    res["rss_mb_after_cap"] = after_cap(res["series"], res["bounds"]["max_points"], res["_update_ms"])
    res = {k: v for k, v in res.items() if not k.startswith("_")}
    res["goals"] = {"rss_ratio_max": 1.1, "update_p99_ratio_max": 1.2,
                    "rss_met": res["rss_mb"]["ratio"] <= 1.1, "update_p99_met": res["update_ms_p99"]["ratio"] <= 1.2}
    res["baseline"] = (
        "update_ms_p99 (the goal): frames 0..999 replayed by a fresh memory (same networks, config and warm-up) "
        "interleaved frame by frame with frames N..N+999 of the lived memory, the first alternating, in the same "
        "seconds; update_ms_p99_sequential and update_ms_sequential: the run's own first and last 1,000 frames, "
        "minutes apart (they move with the VM's speed); RSS: the run's own first and last 1,000 frames (same "
        "process, same map bounds)")
    bench_run.write(args.out, res, CODE_PATHS)
    shown = ("frames", "rss_mb", "update_ms_p99", "update_ms_p99_sequential", "open_fds", "goals")
    print(json.dumps({k: res[k] for k in shown}, indent=2))
    for kind in ("paired", "sequential"):
        for w, stages in res[f"update_ms_{kind}"]["stage_ms"].items():
            print(kind, w, " ".join(f"{k}={v['p50']:.2f}/{v['p99']:.2f}" for k, v in stages.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
