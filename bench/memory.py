"""Benchmark of the memory update: maps of 1e5 / 1e6 points, outside-the-view scaling, naive baseline.

Run: `.venv/bin/python -m bench.memory` (or `make bench-memory`) -> bench/results/memory.json.
Networks are stubbed with constant-time functions, so the numbers are the memory's own work: culling through the
voxel index, insertion into slot buffers, segment grouping, K-NN proposals and zone bookkeeping. The naive baseline
does what the public code does for culling and appending (concatenate every array per step, test every stored point,
tombstones) over the same 50-frame sequence in the same run. The baseline covers cull + append only, not the
instance and zone work: `naive_ratio` divides it by our whole update (which does that work too) and
`naive_ratio_cull_insert_only` by our cull + insert alone, the like-for-like figure. `--quick` uses smaller maps for a
smoke run.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import time
from pathlib import Path

import numpy as np

from bench.common import BenchRun
from runtime.frames.frame import Frame
from runtime.memory import Memory, MemoryConfig
from runtime.memory.cull import frustum_cull_mask

D = 768
W, H = 640, 480
K = np.array([[385.0, 0, 319.5], [0, 385.0, 239.5], [0, 0, 1]])
REGION = (np.array([-6.0, -6.0, 0.0]), np.array([6.0, 6.0, 3.0]))
FAR_OFFSET = np.array([1000.0, 0.0, 0.0])
RESULTS = Path(__file__).resolve().parent / "results" / "memory.json"
CODE_PATHS = ("bench/memory.py", "runtime/memory", "runtime/geometry", "runtime/frames/frame.py")


class StubNetworks:
    """Constant-time networks: fixed outputs, the discriminator always says "new instance"."""

    feature_dim = D

    def __init__(self) -> None:
        self._row = np.zeros(D, np.float32)

    def fingerprint(self) -> str:
        return "bench-stub"

    def encode_instances(self, features, pos_features, mask):
        return np.broadcast_to(self._row, (features.shape[0], D))

    encode_zones = encode_instances

    def discriminate(self, old_features, new_features, delta):
        return np.broadcast_to(np.array([1.0, 0.0], np.float32), (old_features.shape[0], 2))


def pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, np.cross(fwd, right), fwd, (x, y, z)
    return T


def sequence(n: int = 50, seed: int = 0):
    """n frames on a loop through the region: depth 1.5-4 m with 5% holes, 9 block segments, random features."""
    rng = np.random.default_rng(seed)
    v = np.arange(H, dtype=np.float32)[:, None]
    labels = (np.arange(24)[:, None] // 8) * 3 + (np.arange(24)[None, :] // 8)
    frames = []
    for i in range(n):
        a = 2 * math.pi * i / n
        T = pose(3.0 * math.cos(a), 3.0 * math.sin(a), 1.2, a + math.pi / 2)
        depth = (1.5 + 2.5 * v / H + rng.uniform(-0.05, 0.05, (H, W))).astype(np.float32)
        depth[rng.random((H, W)) < 0.05] = 0.0
        frame = Frame(rgb=np.zeros((H, W, 3), np.uint8), depth_m=depth, K=K, stamp_s=i * 0.1, depth_scale_m=0.001,
                      T_world_cam=T, index=i)
        feats = rng.standard_normal((576, D)).astype(np.float16)
        frames.append((frame, feats, labels))
    return frames


def random_points(n: int, offset: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    lo, hi = REGION
    return (rng.uniform(lo, hi, (n, 3)) + offset).astype(np.float32)


def prefill(mem: Memory, near: int, far: int, seed: int = 1, group: int = 192) -> None:
    """Put `near` points in the region and `far` points 1 km away, grouped into instances of `group` points."""
    rng = np.random.default_rng(seed)
    for n, offset in ((near, np.zeros(3)), (far, FAR_OFFSET)):
        done = 0
        while done < n:
            m = min(200_000, n - done)
            pts = random_points(m, offset, rng)
            feats = np.zeros((m, D), np.float16)
            slots = mem.store.insert(pts, rng.uniform(0, 6.28, m), np.full(m, 0.05), feats, seq=-1)
            codes = mem.index.codes_of(pts)
            mem.store.voxel[slots] = codes
            mem.index.insert(slots, codes, pts)
            for s in np.array_split(slots, max(1, m // group)):
                c = mem.store.positions[s].mean(axis=0)
                r = mem.instances.create(np.zeros(D, np.float32), c, s, -1)
                mem.store.instance[s] = r
            done += m


def run_ours(near: int, far: int, frames) -> dict:
    cfg = MemoryConfig(feature_dim=D, initial_capacity=near + far + 60 * 576)
    mem = Memory(StubNetworks(), "reference", cfg)
    prefill(mem, near, far)
    per, cull, insert, in_view, cand_n = [], [], [], [], []
    for frame, feats, labels in frames:
        T = frame.T_world_cam
        cand = mem.index.gather(mem.index.frustum_voxels(T, K, W, H, cfg.cull_far_m))
        live = np.flatnonzero(mem.store.alive)
        if len(in_view) < 5:  # count the points inside the culling frustum (untimed, brute force) on a few frames
            inside = frustum_cull_mask(mem.store.positions[live], T, K, np.full((H, W), 1e9, np.float32))
            in_view.append(int(inside.sum()))
        cand_n.append(cand.size)
        t = time.perf_counter()
        stats = mem.update(frame, feats, labels)
        per.append(1e3 * (time.perf_counter() - t))
        cull.append(stats.stage_ms["cull"])
        insert.append(stats.stage_ms["insert"])
    out = {
        "stored_points": int(mem.store.n_alive),
        "update_ms_p50": float(np.median(per[3:])),
        "update_ms_p90": float(np.percentile(per[3:], 90)),
        "update_ms_p95": float(np.percentile(per[3:], 95)),
        "cull_ms_p50": float(np.median(cull[3:])),
        "cull_insert_ms_p50": float(np.median(np.add(cull, insert)[3:])),
        "points_in_view_mean": float(np.mean(in_view)),
        "candidates_mean": float(np.mean(cand_n)),
        "bytes_per_point": float(mem.store.nbytes_per_slot() + mem.index.nbytes() / max(1, mem.store.n_alive)),
    }
    out["cull_ns_per_point_in_view"] = 1e6 * out["cull_ms_p50"] / max(1.0, out["points_in_view_mean"])
    del mem
    gc.collect()
    return out


def run_naive(near: int, frames) -> dict:
    """The public code's pattern: np.concatenate of every array per step, every point projected, tombstones."""
    rng = np.random.default_rng(1)
    pos = random_points(near, np.zeros(3), rng)
    fts = np.zeros((near, D), np.float16)
    theta = np.zeros(near, np.float32)
    scale = np.zeros(near, np.float32)
    per = []
    for frame, feats, _ in frames:
        t = time.perf_counter()
        T = frame.T_world_cam
        hit = frustum_cull_mask(pos, T, K, frame.depth_m)  # every stored point, tombstones included
        pos[hit] = -10000.0
        fts[hit] = 0
        theta[hit] = 0
        scale[hit] = 0
        new = np.zeros((576, 3), np.float32) + T[:3, 3].astype(np.float32)
        pos = np.concatenate([pos, new])
        fts = np.concatenate([fts, feats])
        theta = np.concatenate([theta, np.zeros(576, np.float32)])
        scale = np.concatenate([scale, np.zeros(576, np.float32)])
        per.append(1e3 * (time.perf_counter() - t))
    return {"update_ms_p50": float(np.median(per[3:])), "update_ms_p95": float(np.percentile(per[3:], 95)),
            "stored_rows": int(pos.shape[0])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small maps (1e4 / 1e5) for a smoke run")
    ap.add_argument("--out", type=Path, default=RESULTS, help="where to write the JSON (default %(default)s)")
    args = ap.parse_args(argv)
    small, large = (10_000, 100_000) if args.quick else (100_000, 1_000_000)
    run = BenchRun.start()
    frames = sequence(50)
    res: dict = {"frames": len(frames), "quick": args.quick,
                 "naive_covers": "cull + append only (every stored point tested, arrays concatenated per step); "
                                 "no instance or zone work, which our update_ms includes"}
    res[f"map_{small}"] = run_ours(small, 0, frames)
    res[f"map_{small}_plus_{10 * small}_outside"] = run_ours(small, 10 * small, frames)
    res[f"map_{large}"] = run_ours(large, 0, frames)
    res["naive"] = run_naive(small, frames)
    base = res[f"map_{small}"]
    res["update_ms_p50"] = {str(small): base["update_ms_p50"], str(large): res[f"map_{large}"]["update_ms_p50"]}
    res["cull_ns_per_point_in_view"] = base["cull_ns_per_point_in_view"]
    res["outside_scaling"] = res[f"map_{small}_plus_{10 * small}_outside"]["update_ms_p50"] / base["update_ms_p50"]
    res["naive_ratio"] = res["naive"]["update_ms_p50"] / base["update_ms_p50"]
    res["naive_ratio_cull_insert_only"] = res["naive"]["update_ms_p50"] / base["cull_insert_ms_p50"]
    res["bytes_per_point"] = res[f"map_{large}"]["bytes_per_point"]
    res["goals"] = {"update_ms_p50_1e5": 5.0, "update_ms_p50_1e6": 15.0, "outside_scaling": 1.5, "naive_ratio": 10.0}
    run.write(args.out, res, CODE_PATHS)
    print(json.dumps({k: res[k] for k in ("update_ms_p50", "cull_ns_per_point_in_view", "outside_scaling",
                                           "naive_ratio", "bytes_per_point")}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
