"""The density bound: at most N stored points per small voxel, newest kept, so a lifelong map reaches a steady size.

The public code keeps every cell of every frame until it is culled (reference §2.3); its episodes are 50 frames long.
A robot that patrols the same rooms for hours re-observes the same surfaces thousands of times, and the copies that
culling cannot reach (behind a surface seen again under odometry drift, beyond the 3 m culling depth) pile up until
`max_points` evicts the oldest points of the whole map, which are the places visited first, not the copies. Bounding
the points per voxel makes a new observation replace the oldest observations of the same place only, so the map of a
bounded space stops growing and what lies elsewhere is kept.
"""

from __future__ import annotations

import numpy as np

from runtime.memory.index import NO_RECORDS, Gathered, VoxelIndex, split_records, voxel_codes
from runtime.memory.store import PatchStore


def superseded(
    store: PatchStore, index: VoxelIndex, new_positions: np.ndarray, voxel_m: float, max_per_voxel: int
) -> np.ndarray:
    """Slots of stored points to drop before inserting `new_positions` [n,3] so no voxel of `voxel_m` holds more
    than `max_per_voxel` points afterwards (the newest stored points of a voxel are kept first).

    The new points are all kept, even where one frame alone puts more than `max_per_voxel` cells into a voxel (close
    to a surface): a frame is never thinned against itself. Candidates come from the index voxels of the new
    points, so the cost grows with the points near the new ones, not with the map.
    """
    return superseded_in_index(store, index, new_positions, voxel_m, max_per_voxel)[0]


def superseded_in_index(
    store: PatchStore, index: VoxelIndex, new_positions: np.ndarray, voxel_m: float, max_per_voxel: int,
    index_codes: np.ndarray | None = None, index_voxels: np.ndarray | None = None,
) -> tuple[np.ndarray, Gathered, np.ndarray]:
    """`superseded`, with the index records it read and the mask of those kept (for `VoxelIndex.keep_gathered`, so
    removing the slots needs no second gather). `index_codes`: the index's codes of `new_positions`, if known;
    `index_voxels`: their distinct values, sorted (= `np.unique(index_codes)`), if known."""
    none = np.zeros(0, np.int64)
    if new_positions.shape[0] == 0 or store.n_alive == 0:
        return none, NO_RECORDS, np.zeros(0, bool)
    new_codes = voxel_codes(np.floor(new_positions / voxel_m))
    wanted, n_new = np.unique(new_codes, return_counts=True)
    if index_voxels is None:
        index_voxels = np.unique(index.codes_of(new_positions) if index_codes is None else index_codes)
    gathered = index.gather_records(index_voxels)
    cand, cand_pos = split_records(gathered[2])
    keep = np.ones(cand.size, bool)
    if cand.size == 0:
        return none, gathered, keep
    old_codes = voxel_codes(np.floor(cand_pos / voxel_m))
    at = np.clip(np.searchsorted(wanted, old_codes), 0, wanted.size - 1)
    shared = np.flatnonzero(wanted[at] == old_codes)
    cand, old_codes, at = cand[shared], old_codes[shared], at[shared]
    if cand.size == 0:
        return none, gathered, keep
    room = np.maximum(0, max_per_voxel - n_new[at])  # old points a voxel may keep beside the new ones
    order = np.lexsort((-cand, -store.seq[cand], old_codes))  # per voxel, newest first (later slot first on a tie)
    codes_sorted = old_codes[order]
    new_run = np.empty(codes_sorted.size, bool)
    new_run[0] = True
    np.not_equal(codes_sorted[1:], codes_sorted[:-1], out=new_run[1:])
    starts = np.flatnonzero(new_run)
    rank = np.arange(codes_sorted.size) - np.repeat(starts, np.diff(starts, append=codes_sorted.size))
    drop = order[rank >= room[order]]
    keep[shared[drop]] = False
    return np.sort(cand[drop]), gathered, keep
