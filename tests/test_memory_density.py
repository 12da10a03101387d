"""The density bound (`[memory] max_points_per_voxel`): newest points kept per voxel, a steady map of a bounded space,
places elsewhere kept; and one re-encode per instance per update in the paper profile."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.errors import ConfigError
from runtime.memory.config import MemoryConfig
from runtime.memory.density import superseded
from runtime.memory.index import VoxelIndex
from runtime.memory.instances import centre_of
from runtime.memory.memory import Memory
from runtime.memory.store import PatchStore
from tests.test_memory_support import (
    OracleNetworks,
    cell_labels,
    make_frame,
    onehot_features,
    pose_looking,
    room_boxes,
)

D = 32


def _store_with(points_by_frame: list[np.ndarray]) -> tuple[PatchStore, VoxelIndex, list[np.ndarray]]:
    store, index = PatchStore(8, 16), VoxelIndex(0.5)
    slots_by_frame = []
    for seq, pts in enumerate(points_by_frame):
        n = len(pts)
        slots = store.insert(np.asarray(pts, np.float32), np.zeros(n), np.zeros(n), np.zeros((n, 8)), seq=seq)
        index.insert(slots, index.codes_of(store.positions[slots]), store.positions[slots])
        slots_by_frame.append(slots)
    return store, index, slots_by_frame


def test_newest_points_of_a_voxel_are_kept_and_other_voxels_untouched() -> None:
    a = [[0.05, 0.05, 0.05], [0.2, 0.1, 0.1]]  # both in the 0.25 m voxel at the origin
    b = [[1.1, 1.1, 0.1]]  # another voxel
    store, index, frames = _store_with([a, a + b, a])  # seq 0: 2 in A; seq 1: 2 in A, 1 in B; seq 2: 2 in A
    drop = superseded(store, index, np.array([[0.1, 0.1, 0.1]], np.float32), 0.25, 3)
    # voxel A holds 6 old points; 1 new point leaves room for 2 old ones: the two of seq 2 stay, all older go
    np.testing.assert_array_equal(drop, np.sort(np.concatenate([frames[0], frames[1][:2]])))
    assert frames[1][2] not in drop


def test_a_frame_is_never_thinned_against_itself() -> None:
    store, index, frames = _store_with([[[0.1, 0.1, 0.1]]])
    new = np.full((5, 3), 0.12, np.float32)  # one frame puts 5 cells into one voxel (close to a surface)
    np.testing.assert_array_equal(superseded(store, index, new, 0.25, 2), frames[0])
    assert superseded(store, index, np.zeros((0, 3), np.float32), 0.25, 2).size == 0


def test_bound_holds_against_a_brute_force_count() -> None:
    """Random frames into a few voxels: after each frame, every voxel holds at most max(N, that frame's own points
    there), and the old points kept are the newest ones (checked by sorting on insertion frame, independently)."""
    rng = np.random.default_rng(3)
    store, index, voxel_m, cap = PatchStore(8, 16), VoxelIndex(0.5), 0.25, 3
    for seq in range(60):
        n = int(rng.integers(1, 6))
        pts = rng.uniform(-0.6, 0.6, (n, 3)).astype(np.float32)
        before = {int(s): int(store.seq[s]) for s in np.flatnonzero(store.alive)}
        drop = superseded(store, index, pts, voxel_m, cap)
        store.release(drop)
        for bucket in index.buckets.values():
            bucket.keep(store.alive[bucket.view()])
        key = lambda p: tuple(np.floor(np.asarray(p) / voxel_m).astype(int))  # noqa: E731
        new_count: dict[tuple, int] = {}
        for p in pts:
            new_count[key(p)] = new_count.get(key(p), 0) + 1
        for vox, n_new in new_count.items():
            kept = [sq for s, sq in before.items() if store.alive[s] and key(store.positions[s]) == vox]
            gone = [sq for s, sq in before.items() if not store.alive[s] and key(store.positions[s]) == vox]
            assert len(kept) + n_new <= max(cap, n_new)
            assert not gone or not kept or min(kept) >= max(gone), "an older point was kept over a newer one"
            assert len(kept) == min(len(kept) + len(gone), max(0, cap - n_new)), "only the excess is dropped"
        untouched = [s for s in before if key(store.positions[s]) not in new_count]
        assert store.alive[untouched].all()
        slots = store.insert(pts, np.zeros(n), np.zeros(n), np.zeros((n, 8)), seq=seq)
        index.insert(slots, index.codes_of(store.positions[slots]), store.positions[slots])


def test_voxel_must_nest_in_the_index_voxel() -> None:
    with pytest.raises(ConfigError, match="density_voxel_m .* must divide index_voxel_m"):
        MemoryConfig(density_voxel_m=0.3)
    with pytest.raises(ConfigError, match="density_voxel_m must be at least 0.01 m"):
        MemoryConfig(density_voxel_m=1e-300)  # divides 0.5 m "a whole number of times", but no key could hold it
    for bad in (0, 10**20):  # 10**20: no int64 holds it, the bound's arithmetic would overflow at the first update
        with pytest.raises(ConfigError, match="max_points_per_voxel must be None or >= 1"):
            MemoryConfig(max_points_per_voxel=bad)


def _watch(mem: Memory, poses: list[np.ndarray], start: int, boxes) -> int:
    for k, T in enumerate(poses):
        frame = make_frame(boxes, T, index=start + k)
        labels = cell_labels(frame)
        mem.update(frame, onehot_features(labels, D), labels)
    return start + len(poses)


def _room_run(bound: int | None, max_points: int) -> tuple[Memory, list[int], set[int]]:
    """Look at the corner with object 13 once, then watch the opposite corner for 160 frames with 8 cm of pose
    jitter (localisation error). Returns the memory, its point counts over the watch, and the GT ids of the first
    corner that survive."""
    boxes = room_boxes()
    mem = Memory(OracleNetworks(D), "paper", MemoryConfig(feature_dim=D, max_points=max_points,
                                                          max_points_per_voxel=bound))
    first = [pose_looking(0.0, 0.0, 1.0, math.radians(a), 0.3) for a in (-135, -125, -145)]
    k = _watch(mem, first, 0, boxes)
    seen_first = {int(g) for g in np.unique(mem.store.features[mem.store.alive].argmax(axis=1))}
    rng = np.random.default_rng(0)
    counts = []
    for _ in range(160):
        dx, dy = rng.uniform(-0.08, 0.08, 2)
        T = pose_looking(dx, dy, 1.0, math.radians(45 + rng.uniform(-8, 8)), 0.3)
        k = _watch(mem, [T], k, boxes)
        counts.append(mem.store.n_alive)
    alive = mem.store.features[mem.store.alive].argmax(axis=1)
    return mem, counts, seen_first & {int(g) for g in np.unique(alive)}


def test_a_watched_room_stops_growing_and_the_first_corner_is_kept() -> None:
    cap = 12_000
    bounded, counts, kept = _room_run(8, cap)
    assert max(counts[80:]) <= 1.05 * counts[79], "the map of a bounded view must stop growing"
    assert max(counts) < cap  # the density bound, not max_points, holds it
    assert 13 in kept, "the first corner's object must survive the watch"
    # the same run without the density bound fills max_points with copies and evicts the first corner
    _, counts_unbounded, kept_unbounded = _room_run(None, cap)
    assert max(counts_unbounded) == cap
    assert 13 not in kept_unbounded


def test_paper_profile_reencodes_each_instance_once_and_keeps_it_current() -> None:
    """Culling and the density bound both take points from instances in one update: each is re-encoded once, after
    the merges, and every live instance's feature and centre match its members afterwards."""
    boxes = room_boxes()
    mem = Memory(OracleNetworks(D), "paper", MemoryConfig(feature_dim=D, max_points_per_voxel=4))
    calls: list[list[int]] = []
    reencode = mem._reencode
    mem._reencode = lambda rows, *a: (calls.append(list(rows)), reencode(rows, *a))[1]
    rng = np.random.default_rng(1)
    lost = 0
    for k in range(40):
        T = pose_looking(*rng.uniform(-0.3, 0.3, 2), 1.0, math.radians(45 + 20 * math.sin(k / 3)), 0.3)
        frame = make_frame(boxes, T, index=k)
        labels = cell_labels(frame)
        calls.clear()
        stats = mem.update(frame, onehot_features(labels, D), labels)
        rows = [r for c in calls for r in c]
        assert len(rows) == len(set(rows)), f"frame {k}: an instance was re-encoded twice: {calls}"
        lost += stats.replaced + stats.culled
        for r in mem.instances.live_rows().tolist():
            members = mem.instances.members[r]
            feats = mem.store.features[members].astype(np.float32).mean(axis=0)
            np.testing.assert_allclose(mem.instances.features[r], feats, atol=1e-3, err_msg=f"instance {r}")
            np.testing.assert_allclose(mem.instances.positions[r], centre_of(mem.store, members), atol=1e-4)
    assert lost > 0
