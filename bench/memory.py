"""Benchmark of the memory update as a robot runs it: maps of 1e5 / 1e6 points, both compat profiles, stages.

Run: `.venv/bin/python -m bench.memory` (or `make bench-memory`) -> bench/results/memory.json.
The memory runs with the Scout Mini file's `[memory]` bounds (density bound on; `max_points` raised to the map's size,
so a map of 1e6 points can exist: eviction is measured by bench-soak_capped), background handling on, in the `paper` and
the `reference` profile. Networks are stubbed with constant-time functions, so the numbers are the memory's own work;
the stub's instance encoder takes its features in float16, as a current build's does (the memory hands over its stored
rows; a build exported before float16 inputs costs a host cast per padded batch more); each update's stages (cull,
insert, density, evict, background, grouping, proposals, merges, reencode, zones) are reported as p50 / p95, and
`update_cpu_p95_over_p50_*` gives the tail in CPU time beside the wall-clock one (a preempted update is slow on the wall
clock only). The maps are filled at the density the bound allows (random points, at most `max_points_per_voxel` per
voxel; the 1e6 map covers ten times the floor area of the 1e5 one), cut into compact instances of 192 points. Random
volumes are harder than a depth camera's surfaces: each view cuts through ~30 instances, which the `paper` profile
re-encodes from all their remaining points (its largest stage).

Like-for-like baseline (`public_cull_append`): what the public code does per frame for culling and storing
(reference §2.3, §3: every stored row projected, sentinels included; culled rows overwritten with sentinels; every
global array concatenated with the frame's 576 rows), transcribed to numpy, run on the same stored points and the
same frames. `like_for_like_ratio_*` divides its p50 by the p50 of our cull + insert + density bound (+ eviction),
the same work; `whole_update_ratio_*` divides it by our whole update, which also does the instance and zone work
(labelled, no goal). `--quick` uses smaller maps for a smoke run.

Warm-up: before the timed maps, one untimed map of the small size is built and updated (10 frames) and thrown away,
so the first timed map does not pay the process's warm-up (first-touch page faults of the allocator's arenas, lazy
imports, first calls into numpy / OpenCV / SciPy): in an idle run without it, the first map (paper, 1e5) was 1.3x
slower than the same map with 1e6 points added far away that ran right after it (`outside_scaling_paper` 0.79), in
every stage alike. The scene, sizes, poses and what is timed are the same with or without it.

Interleaved pair (`outside_scaling_*`): the ratio of the 1e5 map with 1e6 points 1 km outside the view over the 1e5
map alone was taken from two maps timed one after the other, so the VM's drift between them landed in it (the paper
profile's 1.62 had every stage of the second map slower alike, `background` and `grouping` included, which never see
the far points). The two maps are now built first and updated frame by frame in one loop (frame i of both, the map
that goes first alternating, so each map's cache footprint falls on the other alike and a frame's depth summary is
computed by either first half the time): `profiles.*.map_<n>_interleaved` and `map_<n>_plus_<10n>_outside` are that
pair, same frames, same statistic (p50 of updates 3..49). `map_<n>` is still the map alone, run by itself before them:
the update and like-for-like figures come from it, as before. Interleaving makes both maps of the pair slower than a map
alone (each one's updates evict the other's data from the caches): the pair gives the ratio, not the update time.

Rounds and the paired baseline (`map_<n>`, `public_cull_append`, `rounds_<n>`): this VM's throughput drifts by up to
1.5-2x between phases seconds to minutes apart (CPU time alike: noisy neighbours, not steal), so one map timed once
landed wherever the phase was, and its like-for-like ratio divided two figures taken a second apart. The 1e5 map and
the public baseline now run in `ROUNDS` (5) rounds spread over the profile's part of the run (the outside pair after
the first, the 1e6 map after the third); each round is a fresh prefilled map (the same points, frames and
seed every round) and a fresh public state, updated in blocks of `BLOCK` frames that alternate between the two sides
(which side goes first alternating from block to block), so both sides of the ratio share the same seconds. The first
update of every block is left out on both sides (it follows the other side's block, whose data evicted the caches:
the public side moves the whole ~150 MB feature array per frame), as are a map's first 3 updates. `map_<n>` and
`public_cull_append` are the median round (by our update p50); `rounds_<n>` lists every round's figures, and the
like-for-like ratio is the median of the rounds' ratios, each taken within its round. Targets, frames, map sizes and
what is timed are the same as a single run's.

Each goal in `goals` names the figure of the same key; `goal_kinds` says whether the figure must be at most or at
least the goal.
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
from runtime.compat import get_compat
from runtime.config.robot import load_robot_config
from runtime.frames.frame import Frame
from runtime.memory import Memory
from runtime.memory.cull import fill_depth_holes, frustum_cull_mask
from runtime.memory.readout import UpdateStats
from runtime.memory.zones import cell_codes

D = 768
W, H = 640, 480
K = np.array([[385.0, 0, 319.5], [0, 385.0, 239.5], [0, 0, 1]])
REGION = (np.array([-6.0, -6.0, 0.0]), np.array([6.0, 6.0, 3.0]))
FAR_OFFSET = np.array([1000.0, 0.0, 0.0])
RESULTS = Path(__file__).resolve().parent / "results" / "memory.json"
CODE_PATHS = ("bench/memory.py", "runtime/memory", "runtime/geometry", "runtime/frames/frame.py", "runtime/compat.py",
              "runtime/config/robots/scout_mini_d435i.toml")
PROFILES = ("paper", "reference")
STAGES = ("cull", "insert", "density", "evict", "background", "grouping", "proposals", "merges", "reencode", "zones")
LOSS_STAGES = ("cull", "insert", "density", "evict")  # what the public code's cull + append does
ROUNDS = 5  # rounds of the 1e5 map + public baseline per profile (module docstring: rounds and the paired baseline)
BLOCK = 10  # frames per block of one side before the other side's block
WARM_UPDATES = 3  # a map's first updates, left out of every statistic


class StubNetworks:
    """Constant-time networks: fixed outputs, the discriminator always says "new instance". The instance features
    go in float16, as a current build's instance encoder takes them (its graph casts them; builds exported before
    float16 inputs took float32, for which the memory casts every padded batch on the host first)."""

    feature_dim = D
    instance_feature_dtype = np.float16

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


def random_points(n: int, offset: np.ndarray, rng: np.random.Generator, area: float = 1.0) -> np.ndarray:
    lo, hi = REGION
    grow = np.array([math.sqrt(area), math.sqrt(area), 1.0])
    return (rng.uniform(lo * grow, hi * grow, (n, 3)) + offset).astype(np.float32)


def bounded_points(n: int, offset: np.ndarray, rng: np.random.Generator, area: float, voxel_m: float, cap: int
                   ) -> np.ndarray:
    """n random points in the region (floor area times `area`), at most `cap` per cube of `voxel_m`."""
    out = np.zeros((0, 3), np.float32)
    while out.shape[0] < n:
        pts = np.vstack([out, random_points(n - out.shape[0] + n // 20 + 16, offset, rng, area)])
        _, inv = np.unique(np.floor(pts / voxel_m).astype(np.int64), axis=0, return_inverse=True)
        order = np.argsort(inv.reshape(-1), kind="stable")
        inv_sorted = inv.reshape(-1)[order]
        starts = np.flatnonzero(np.r_[True, inv_sorted[1:] != inv_sorted[:-1]])
        rank = np.arange(inv_sorted.size) - np.repeat(starts, np.diff(np.r_[starts, inv_sorted.size]))
        out = pts[np.sort(order[rank < cap])][:n]
    return out


def prefill(mem: Memory, near: int, far: int, area: float, seed: int = 1, group: int = 192) -> np.ndarray:
    """Put `near` points in the region and `far` points 1 km away, grouped into compact instances of `group` points;
    returns the positions of the near points (the public baseline stores the same ones)."""
    rng = np.random.default_rng(seed)
    cfg = mem.config
    cap = cfg.max_points_per_voxel or 2**31 - 1
    near_pts = np.zeros((0, 3), np.float32)
    for n, offset in ((near, np.zeros(3)), (far, FAR_OFFSET)):
        if n == 0:
            continue
        pts_all = bounded_points(n, offset, rng, area if offset is not FAR_OFFSET else 10.0 * area,
                                 cfg.density_voxel_m, cap)
        # instances are compact, as objects are: points ordered by 1 m cell, then cut into groups
        cells = np.floor(pts_all).astype(np.int64)
        pts_all = pts_all[np.lexsort((cells[:, 2], cells[:, 1], cells[:, 0]))]
        if offset is not FAR_OFFSET:
            near_pts = pts_all
        for lo in range(0, n, 200_000):
            pts = pts_all[lo : lo + 200_000]
            m = pts.shape[0]
            slots = mem.store.insert(pts, rng.uniform(0, 6.28, m), np.full(m, 0.05), np.zeros((m, D), np.float16),
                                     seq=-1)
            codes = mem.index.codes_of(pts)
            mem.store.voxel[slots] = codes
            mem.index.insert(slots, codes, pts)
            for s in np.array_split(slots, max(1, m // group)):
                c = mem.store.positions[s].mean(axis=0)
                r = mem.instances.create(np.zeros(D, np.float32), c, s, int(cell_codes(c[None], cfg.zone_size_m)[0]))
                mem.store.instance[s] = r
    # the zones of those instances, as the updates that stored them would have left them (untimed)
    mem._update_zones(np.unique(mem.instances.cell[mem.instances.live_rows()]), UpdateStats())
    return near_pts


def pct(v, q: float) -> float:
    return float(np.percentile(np.asarray(v, np.float64), q))


def robot_config(map_points: int):
    """The Scout Mini file's [memory] bounds; `max_points` raised so a map of `map_points` fits (eviction: soak)."""
    limits = load_robot_config("scout_mini_d435i").memory
    cfg = limits.memory_config(D)
    from dataclasses import replace

    cap = max(cfg.max_points or 0, map_points + 60 * 576)
    return replace(cfg, max_points=cap, initial_capacity=map_points + 60 * 576)


class MapRun:
    """One prefilled memory and the timings of its updates (`step` per frame, `result` at the end)."""

    def __init__(self, profile: str, near: int, far: int, frames, area: float = 1.0) -> None:
        cfg = robot_config(near + far)
        self.mem = Memory(StubNetworks(), profile, cfg)
        self.near_pts = prefill(self.mem, near, far, area)
        self.per: list[float] = []
        self.cpu: list[float] = []
        self.stages: dict[str, list[float]] = {k: [] for k in STAGES}
        # the points inside the culling frustum of the first frames, in the prefilled map (brute force, before the
        # timed loop: run between timed updates, its whole-map temporaries evicted the caches and made the next
        # updates slow)
        live = np.flatnonzero(self.mem.store.alive)
        depth = np.full((H, W), 1e9, np.float32)
        self.in_view = [int(frustum_cull_mask(self.mem.store.positions[live], f.T_world_cam, K, depth).sum())
                        for f, _, _ in frames[:5]]
        del live, depth
        gc.collect()

    def step(self, frame, feats, labels) -> None:
        c = time.process_time()
        t = time.perf_counter()
        stats = self.mem.update(frame, feats, labels)
        self.per.append(1e3 * (time.perf_counter() - t))
        self.cpu.append(1e3 * (time.process_time() - c))
        for k in STAGES:
            self.stages[k].append(stats.stage_ms.get(k, 0.0))

    def result(self, timed: np.ndarray | None = None) -> dict:
        """The figures of this map over the updates `timed` (default: all but the first `WARM_UPDATES`); drops the
        memory."""
        per, cpu, stages, mem = self.per, self.cpu, self.stages, self.mem
        w = slice(WARM_UPDATES, None) if timed is None else timed
        loss = np.sum([stages[k] for k in LOSS_STAGES], axis=0)
        per, cpu = np.asarray(per)[w], np.asarray(cpu)[w]
        stages = {k: np.asarray(v)[w] for k, v in stages.items()}
        loss = loss[w]
        out = {
            "stored_points": int(mem.store.n_alive),
            "updates_timed": int(per.size),
            "update_ms_p50": pct(per, 50), "update_ms_p95": pct(per, 95),
            "update_cpu_ms_p50": pct(cpu, 50), "update_cpu_ms_p95": pct(cpu, 95),
            "cull_insert_density_ms_p50": pct(loss, 50), "cull_insert_density_ms_p95": pct(loss, 95),
            "stages_ms_p50": {k: pct(v, 50) for k, v in stages.items()},
            "stages_ms_p95": {k: pct(v, 95) for k, v in stages.items()},
            "points_in_view_mean": float(np.mean(self.in_view)),
            "bytes_per_point": float(mem.store.nbytes_per_slot() + mem.index.nbytes() / max(1, mem.store.n_alive)),
        }
        out["cull_ns_per_point_in_view"] = 1e6 * out["stages_ms_p50"]["cull"] / max(1.0, out["points_in_view_mean"])
        del self.mem, mem
        gc.collect()
        return out


def run_ours(profile: str, near: int, far: int, frames, area: float = 1.0) -> tuple[dict, np.ndarray]:
    """One map's updates over `frames`, alone; returns its figures and its near points."""
    run = MapRun(profile, near, far, frames, area)
    for frame, feats, labels in frames:
        run.step(frame, feats, labels)
    return run.result(), run.near_pts


def run_interleaved(runs: list[MapRun], frames) -> list[dict]:
    """The maps' updates interleaved frame by frame (frame i of every map, then frame i + 1), the map that goes first
    alternating, so the VM's drift and each map's cache pollution of the next fall on all of them alike."""
    for i, (frame, feats, labels) in enumerate(frames):
        for run in (runs if i % 2 == 0 else runs[::-1]):
            run.step(frame, feats, labels)
    return [r.result() for r in runs]


class PublicRun:
    """The public code's cull + append per frame (reference §2.3, §3), in numpy: every stored row projected
    (sentinels included) with the reference profile's culling rules, culled rows overwritten with sentinels, every
    array concatenated with the frame's rows. `step` per frame, `result` at the end."""

    def __init__(self, stored: np.ndarray) -> None:
        self.prof = get_compat("reference")
        n = stored.shape[0]
        self.pos = stored.copy()
        self.fts = np.zeros((n, D), np.float16)
        self.theta = np.zeros(n, np.float32)
        self.scale = np.zeros(n, np.float32)
        self.per: list[float] = []

    def step(self, frame, feats, _labels=None) -> None:
        prof = self.prof
        t = time.perf_counter()
        T = frame.T_world_cam
        depth = fill_depth_holes(frame.depth_m)  # preprocess_depth over the whole image (reference §1.2 step 4)
        hit = frustum_cull_mask(self.pos, T, K, depth, trunc_pixels=prof.cull_trunc_pixels,
                                far_inclusive=prof.cull_far_inclusive, fill_holes=prof.cull_fill_holes)
        self.pos[hit] = -10000.0
        self.fts[hit] = 0
        self.theta[hit] = 0
        self.scale[hit] = 0
        new = np.zeros((576, 3), np.float32) + T[:3, 3].astype(np.float32)
        self.pos = np.concatenate([self.pos, new])
        self.fts = np.concatenate([self.fts, feats])
        self.theta = np.concatenate([self.theta, np.zeros(576, np.float32)])
        self.scale = np.concatenate([self.scale, np.zeros(576, np.float32)])
        self.per.append(1e3 * (time.perf_counter() - t))

    def result(self, timed: np.ndarray | None = None) -> dict:
        per = np.asarray(self.per)[slice(WARM_UPDATES, None) if timed is None else timed]
        out = {"cull_append_ms_p50": pct(per, 50), "cull_append_ms_p95": pct(per, 95),
               "stored_rows": int(self.pos.shape[0]), "updates_timed": int(per.size)}
        del self.pos, self.fts, self.theta, self.scale
        gc.collect()
        return out


def timed_updates(n_frames: int, block: int = BLOCK) -> np.ndarray:
    """Indices of the updates a blocked run times: all but a map's first `WARM_UPDATES` and each block's first."""
    keep = np.ones(n_frames, bool)
    keep[:WARM_UPDATES] = False
    keep[::block] = False
    return np.flatnonzero(keep)


def run_paired(profile: str, near: int, frames, block: int = BLOCK) -> tuple[dict, dict]:
    """One round: a fresh prefilled map and a fresh public state on the same points, updated in alternating blocks
    of `block` frames (the side that goes first alternating per block); returns (ours, public) over the same
    `timed_updates`, and the round's like-for-like ratio in ours."""
    ours = MapRun(profile, near, 0, frames)
    public = PublicRun(ours.near_pts)
    for b, lo in enumerate(range(0, len(frames), block)):
        sides = (ours, public) if b % 2 == 0 else (public, ours)
        for side in sides:
            for frame, feats, labels in frames[lo : lo + block]:
                side.step(frame, feats, labels)
    timed = timed_updates(len(frames), block)
    mine, theirs = ours.result(timed), public.result(timed)
    mine["like_for_like_ratio"] = theirs["cull_append_ms_p50"] / mine["cull_insert_density_ms_p50"]
    mine["whole_update_ratio"] = theirs["cull_append_ms_p50"] / mine["update_ms_p50"]
    return mine, theirs


def median_round(rounds: list[tuple[dict, dict]]) -> tuple[dict, dict]:
    """The round whose update p50 is the median of the rounds' (an odd number of rounds: one of them)."""
    order = sorted(range(len(rounds)), key=lambda i: rounds[i][0]["update_ms_p50"])
    return rounds[order[len(order) // 2]]


def profile_runs(profile: str, small: int, large: int, frames) -> tuple[dict, list[tuple[dict, dict]]]:
    """One profile's maps: `ROUNDS` paired rounds of the small map with the public baseline, spread over the
    profile's part of the run (the outside pair and the large map run between them), the outside pair and the large
    map. Returns the maps' figures (the median round as `map_<small>` and `public_cull_append`, every
    round in `rounds_<small>`) and the rounds."""
    runs: dict = {}

    def outside_pair() -> None:
        # the two maps whose ratio is `outside_scaling`, updated in the same seconds (run_interleaved): the map alone
        # again, beside the map with the points outside
        pair = [MapRun(profile, small, 0, frames), MapRun(profile, small, 10 * small, frames)]
        runs[f"map_{small}_interleaved"], runs[f"map_{small}_plus_{10 * small}_outside"] = run_interleaved(pair, frames)

    def large_map() -> None:
        runs[f"map_{large}"], _ = run_ours(profile, large, 0, frames, area=large / small)

    between = (outside_pair, large_map)
    # each of them after the round that spreads them evenly among the rounds (5 rounds: after the 1st and the 3rd)
    after = [max(0, (j + 1) * ROUNDS // (len(between) + 1) - 1) for j in range(len(between))]
    rounds = []
    for i in range(ROUNDS):
        rounds.append(run_paired(profile, small, frames))
        for job, a in zip(between, after):
            if a == i:
                job()
    runs[f"map_{small}"], runs["public_cull_append"] = median_round(rounds)
    runs[f"rounds_{small}"] = [
        {"update_ms_p50": o["update_ms_p50"], "update_ms_p95": o["update_ms_p95"],
         "cull_insert_density_ms_p50": o["cull_insert_density_ms_p50"],
         "public_cull_append_ms_p50": q["cull_append_ms_p50"], "like_for_like_ratio": o["like_for_like_ratio"],
         "whole_update_ratio": o["whole_update_ratio"]} for o, q in rounds]
    return runs, rounds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small maps (1e4 / 1e5) for a smoke run")
    ap.add_argument("--out", type=Path, default=RESULTS, help="where to write the JSON (default %(default)s)")
    args = ap.parse_args(argv)
    small, large = (10_000, 100_000) if args.quick else (100_000, 1_000_000)
    tags = {small: "1e4" if args.quick else "1e5", large: "1e5" if args.quick else "1e6"}
    run = BenchRun.start()
    frames = sequence(50)
    res: dict = {"frames": len(frames), "quick": args.quick, "profiles": {},
                 "config": "scout_mini_d435i [memory] bounds, max_points raised to the map size; background on",
                 "warm_up": f"one untimed {PROFILES[0]} map of {small} points, 10 frames, before the timed maps",
                 "outside_pair": f"outside_scaling: map_{small}_interleaved and map_{small}_plus_{10 * small}_outside "
                                 f"updated frame by frame in one loop (the first alternating)",
                 "rounds": f"map_{small} and public_cull_append: the median of {ROUNDS} rounds (by our update p50), "
                           f"each a fresh map and public state updated in alternating blocks of {BLOCK} frames, the "
                           f"first update of each block left out on both sides; the like-for-like and whole-update "
                           f"ratios are the median of the rounds' own ratios (rounds_{small})",
                 "public_cull_append_covers": "cull + append only (every stored row tested, arrays concatenated per "
                                              "step); like_for_like_ratio divides it by our cull + insert + density "
                                              "(+ evict); whole_update_ratio by our whole update (instances, zones)"}
    goals: dict[str, float] = {}
    kinds: dict[str, str] = {}
    run_ours(PROFILES[0], small, 0, frames[:10])  # warm-up, untimed (module docstring)
    for profile in PROFILES:
        runs, rounds = profile_runs(profile, small, large, frames)
        res["profiles"][profile] = runs
        for n in (small, large):
            r = runs[f"map_{n}"]
            key = f"update_ms_p50_at_{tags[n]}_{profile}"
            res[key] = r["update_ms_p50"]
            goals[key], kinds[key] = (5.0 if n == small else 15.0), "at_most"
            key = f"update_p95_over_p50_at_{tags[n]}_{profile}"
            res[key] = r["update_ms_p95"] / r["update_ms_p50"]
            goals[key], kinds[key] = 1.5, "at_most"
            # the same ratio in CPU time (no goal): under load it tells the update's own tail from preemption
            res[f"update_cpu_p95_over_p50_at_{tags[n]}_{profile}"] = r["update_cpu_ms_p95"] / r["update_cpu_ms_p50"]
        key = f"like_for_like_ratio_at_{tags[small]}_{profile}"
        res[key] = float(np.median([o["like_for_like_ratio"] for o, _ in rounds]))
        goals[key], kinds[key] = 10.0, "at_least"
        res[f"whole_update_ratio_at_{tags[small]}_{profile}"] = float(np.median([o["whole_update_ratio"]
                                                                                 for o, _ in rounds]))
        key = f"outside_scaling_{profile}"
        res[key] = (runs[f"map_{small}_plus_{10 * small}_outside"]["update_ms_p50"]
                    / runs[f"map_{small}_interleaved"]["update_ms_p50"])
        goals[key], kinds[key] = 1.5, "at_most"
    res["bytes_per_point"] = res["profiles"]["reference"][f"map_{large}"]["bytes_per_point"]
    res["goals"] = goals
    res["goal_kinds"] = kinds
    run.write(args.out, res, CODE_PATHS)
    shown = {k: v for k, v in res.items() if k.startswith(("whole_", "update_cpu_p95"))}
    print(json.dumps({k: res[k] for k in goals} | shown, indent=2))
    for profile in PROFILES:
        for name, r in res["profiles"][profile].items():
            if "stages_ms_p50" in r:
                print(profile, name, {k: round(v, 2) for k, v in r["stages_ms_p50"].items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
