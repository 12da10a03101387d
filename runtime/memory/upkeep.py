"""What follows a loss of points (`Memory`'s second job): removing culled, evicted or superseded points from their
instances and zones, re-encoding the instances that lost some, and rebuilding the zones of the cells that changed.

A mixin of `Memory`: it reads and writes the memory's store, index, instance and zone tables, its compat profile
and config, and adds its time to the update's `stage_ms` (`_lap`).
"""

from __future__ import annotations

import time

import numpy as np

from runtime.memory.index import Gathered
from runtime.memory.instances import centres_of, encode_point_sets
from runtime.memory.readout import UpdateStats
from runtime.memory.scratch import EncodeScratch
from runtime.memory.zones import cell_centres, cell_codes, encode_zones


class PointUpkeep:
    """Removal, re-encoding and zone refresh for `Memory` (see the module docstring)."""

    _stage_ms: dict[str, float]
    _encode_scratch: EncodeScratch

    def _lap(self, name: str, t0: float) -> float:
        """Add the time since `t0` to stage `name` of this update; returns now."""
        t = time.perf_counter()
        self._stage_ms[name] = self._stage_ms.get(name, 0.0) + 1e3 * (t - t0)
        return t

    def _reencode_stale(self, rows: list[int], dirty_cells: set[int]) -> None:
        """Re-encode the instances that lost some of their points this update (to culling, eviction or the density
        bound) when no merge call is left to carry them; their old and new zone cells are made dirty."""
        self._reencode(rows, dirty_cells, set(rows))

    def _reencode(self, rows: list[int], dirty_cells: set[int] | None = None, stale: set[int] = frozenset()
                  ) -> list[int]:
        """Re-centre and re-encode instances from all their member points (one batched call); returns old cells.
        The old and new zone cells of the rows in `stale` are added to `dirty_cells`."""
        if not rows:
            return []
        t0 = time.perf_counter()
        inst = self.instances
        sets = inst.members.many(rows, self._owned_members_many)
        centres = centres_of(self.store, sets)
        feats = encode_point_sets(
            self.networks, self.store, sets, centres, self.compat.norm_of_world_position,
            self.config.max_points_per_encoding, self._encode_scratch,
        )
        at = np.asarray(rows, np.int64)  # distinct rows
        old_cells = inst.cell[at].tolist()
        new_cells = cell_codes(centres, self.config.zone_size_m).tolist()
        inst.features[at] = feats
        inst.positions[at] = centres
        for r, old, new in zip(rows, old_cells, new_cells, strict=True):
            if old != new:
                inst.set_cell(r, new)
        inst.mark_moved(rows)
        if dirty_cells is not None:
            for r, old, new in zip(rows, old_cells, new_cells, strict=True):
                if r in stale:
                    dirty_cells.update((old, new))
        self._lap("reencode", t0)
        return old_cells

    def _remove_points(self, slots: np.ndarray, stats: UpdateStats, defer: set[int] | None = None,
                       gathered: tuple[Gathered, np.ndarray] | None = None) -> set[int]:
        """Drop points (culled, evicted or superseded) and update their instances/zones; returns zone cells to
        refresh. With `defer`, the instances the profile re-encodes after a partial loss are added to it instead.
        `gathered`: the index records the slots were picked from (`VoxelIndex.gather_records`) and the mask of
        those kept, so the index is filtered without a second gather (the culling case).

        Owners only get their live counts lowered (their member arrays are filtered lazily on the next read), so the
        cost does not grow with the number of instances a cull touches.
        """
        dirty: set[int] = set()
        if slots.size == 0:
            return dirty
        store, inst = self.store, self.instances
        owners = store.instance[slots]
        codes = store.voxel[slots] if gathered is None else None
        store.release(slots)
        if codes is not None:
            self.index.remove_dead(codes, store.alive)
        else:
            self.index.keep_gathered(*gathered)
        emptied, partial = inst.members.drop(owners[owners >= 0])
        for r in emptied.tolist():
            # discard: all points culled (reference §3, "instance discard")
            cell = int(inst.cell[r])
            z = self.zone_of_cell.get(cell)
            if z is not None:
                zm = self.zones.members[z]
                self.zones.members[z] = zm[zm != r]
                if self.zones.members[z].size == 0:
                    self._delete_zone(cell, stats)
                elif self.compat.reencode_on_partial_cull:
                    dirty.add(cell)
            inst.delete(r)
            stats.discarded += 1
        if self.compat.reencode_on_partial_cull and partial.size and defer is not None:
            defer.update(partial.tolist())
        elif self.compat.reencode_on_partial_cull and partial.size:
            rows = partial.tolist()
            old_cells = self._reencode(rows)
            dirty.update(old_cells)
            dirty.update(int(inst.cell[r]) for r in rows)
        return dirty

    def _owned_members(self, r: int, members: np.ndarray) -> np.ndarray:
        """The members of instance r that still belong to it (lazy filter of `MemberLists`)."""
        return members[self.store.instance[members] == r]

    def _owned_members_many(self, rows: list[int], lists: list[np.ndarray]) -> list[np.ndarray]:
        """`_owned_members` of many rows in one gather (the same arrays, in the same order)."""
        sizes = np.fromiter((m.size for m in lists), np.int64, len(lists))
        flat = np.concatenate(lists)
        own = self.store.instance[flat] == np.repeat(np.asarray(rows, np.int64), sizes)
        ends = np.concatenate([[0], np.cumsum(own)])[np.cumsum(sizes)].tolist()
        kept = flat[own]
        out = [kept[a:b].copy() for a, b in zip([0, *ends[:-1]], ends, strict=True)]
        return out

    def _delete_zone(self, cell: int, stats: UpdateStats) -> None:
        z = self.zone_of_cell.pop(cell)
        self.zones.delete(z)
        stats.zones_removed += 1

    def _update_zones(self, cells: np.ndarray, stats: UpdateStats) -> None:
        """Rebuild membership and features of the given zone cells in one batched encoder call (reference §5)."""
        if cells.size == 0:
            return
        inst, zones, cfg = self.instances, self.zones, self.config
        centres_of_cells = cell_centres(cells, cfg.zone_size_m)
        todo: list[tuple[int, np.ndarray, np.ndarray, np.ndarray | None]] = []
        for i, cell in enumerate(cells.tolist()):
            members = inst.rows_in_cell(cell)
            exists = cell in self.zone_of_cell
            if members.size == 0:
                if exists:
                    self._delete_zone(cell, stats)
                continue
            if exists and self.compat.snap_zone_centres:
                centre = centres_of_cells[i]
                positions = np.repeat(centre[None], members.size, axis=0)  # quantised member positions (§5)
            else:
                positions = inst.positions[members]
                centre = None  # the members' mean, below for every such zone at once
            todo.append((cell, members, positions, centre))
        if not todo:
            return
        todo = _with_mean_centres(todo)
        feats = encode_zones(
            self.networks, inst, [t[1] for t in todo], [t[2] for t in todo], np.stack([t[3] for t in todo]),
            self.compat.norm_of_world_position,
        )
        for i, (cell, members, _, centre) in enumerate(todo):
            z = self.zone_of_cell.get(cell)
            if z is None:
                self.zone_of_cell[cell] = zones.create(feats[i], centre, members, cell)
            else:
                zones.features[z] = feats[i]
                zones.positions[z] = centre
                zones.members[z] = members
            stats.zones_updated += 1


def _with_mean_centres(todo: list[tuple[int, np.ndarray, np.ndarray, np.ndarray | None]]
                       ) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Fill the missing centres with the mean of the zone's member positions: a float64 sum per zone (`reduceat`, the
    same sums as `mean(axis=0)`'s), divided by the count, as float32."""
    need = [j for j, t in enumerate(todo) if t[3] is None]
    if not need:
        return todo  # type: ignore[return-value]
    parts = [todo[j][2] for j in need]
    sizes = np.fromiter((p.shape[0] for p in parts), np.int64, len(parts))
    sums = np.add.reduceat(np.concatenate(parts).astype(np.float64), np.concatenate([[0], np.cumsum(sizes)[:-1]]),
                           axis=0)
    means = (sums / sizes[:, None]).astype(np.float32)
    out = list(todo)
    for k, j in enumerate(need):
        cell, members, positions, _ = todo[j]
        out[j] = (cell, members, positions, means[k])
    return out  # type: ignore[return-value]
