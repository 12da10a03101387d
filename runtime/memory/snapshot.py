"""Persistence of a `Memory`: fingerprint, array state, summary, save/load of .d3m files (a mixin of `Memory`).

Kept apart from the update logic so each file has one job; `Memory` inherits these methods unchanged.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from runtime.memory.config import RUNTIME_BOUNDS
from runtime.memory.index import VoxelIndex
from runtime.memory.layers import RowTable
from runtime.memory.networks import network_fingerprint
from runtime.memory.proposals import ProposalIndex
from runtime.memory.store import PatchStore

log = logging.getLogger("runtime.memory.memory")


class MemorySnapshot:
    """Save/load and state methods of `Memory`; expects the attributes `Memory._reset_state` sets."""

    def fingerprint(self) -> dict:
        """What a saved memory must match to be loaded into this one."""
        return {
            "feature_dim": self.config.feature_dim,
            "profile": self.compat.fingerprint(),
            "config": self.config.fingerprint(),
            "networks": network_fingerprint(self.networks),
        }

    def state(self) -> dict[str, np.ndarray]:
        """Every array of the memory (used by save and by bit-exact comparisons)."""
        st = {}
        st.update(self.store.state())
        st.update(self.index.state())
        st.update(self.instances.state("instances"))
        st.update(self.zones.state("zones"))
        st["memory.frame_count"] = np.array([self.frame_count], np.int64)
        st["memory.trajectory"] = self.trajectory
        st["memory.world_dz"] = self.world_dz
        st["memory.last_pose"] = self.last_pose if self.last_pose is not None else np.full((4, 4), np.nan)
        return st

    def _set_state(self, st: dict[str, np.ndarray]) -> None:
        d = self.config.feature_dim
        store = PatchStore.from_state(d, st)
        if float(st["index.voxel_m"][0]) == self.config.index_voxel_m:
            index = VoxelIndex.from_state(st, store.positions)
        else:
            index = VoxelIndex(self.config.index_voxel_m)
            live = np.flatnonzero(store.alive)
            codes = index.codes_of(store.positions[live])
            store.voxel[live] = codes
            index.insert(live, codes, store.positions[live])
        instances = RowTable.from_state(d, st, "instances")
        instances.members.keep = self._owned_members
        zones = RowTable.from_state(d, st, "zones")
        pose = st["memory.last_pose"]
        frame_count = int(st["memory.frame_count"][0])
        trajectory = st["memory.trajectory"].astype(np.float32).copy()
        if "memory.world_dz" in st:
            world_dz = st["memory.world_dz"].astype(np.float64).copy()
        else:  # files written before points_world existed: heights unknown, taken as not dropped
            log.warning("memory file has no per-frame camera heights; points_world() will be in the memory frame")
            world_dz = np.zeros(frame_count, np.float64)
        self.store, self.index, self.instances, self.zones = store, index, instances, zones
        self.proposals = ProposalIndex()
        self.zone_of_cell = {int(zones.cell[r]): int(r) for r in zones.live_rows()}
        self.frame_count = frame_count
        self.trajectory = trajectory
        self.world_dz = world_dz
        self._points_world = None
        self.last_pose = None if np.isnan(pose).any() else pose.astype(np.float64).copy()
        self.last_geometry = None

    def summary(self) -> dict:
        """Counts per layer and bounds of the stored points (memory frame)."""
        live = np.flatnonzero(self.store.alive)
        pos = self.store.positions[live]
        return {
            "frames": self.frame_count,
            "points": int(live.size),
            "instances": len(self.instances),
            "zones": len(self.zones),
            "bounds_min_m": pos.min(axis=0).tolist() if live.size else None,
            "bounds_max_m": pos.max(axis=0).tolist() if live.size else None,
            "profile": self.compat.name,
        }

    def save(self, path: str | Path) -> Path:
        """Write the whole memory atomically to a versioned, checksummed .d3m file."""
        from runtime.memory.persist import write_d3m

        header = {"fingerprint": self.fingerprint(), "summary": self.summary()}
        return write_d3m(Path(path), header, self.state())

    def load(self, path: str | Path) -> None:
        """Replace this memory by a saved one; refuses (MemoryFileError) on any mismatch and then changes nothing."""
        from runtime.memory.persist import MemoryFileError, read_d3m

        header, arrays = read_d3m(Path(path))
        mine, theirs = self.fingerprint(), header.get("fingerprint", {})
        theirs = dict(theirs) if isinstance(theirs, dict) else {}
        if isinstance(theirs.get("config"), dict):  # maps saved before the bounds left the fingerprint
            theirs["config"] = {k: v for k, v in theirs["config"].items() if k not in RUNTIME_BOUNDS}
        for key in ("feature_dim", "profile", "config", "networks"):
            if theirs.get(key) != mine[key]:
                raise MemoryFileError(
                    f"{path}: saved with a different {key} ({_difference(theirs.get(key), mine[key])}); rebuild "
                    "the map with `dynam3d explore` for this build and compat profile"
                )
        try:  # _set_state builds everything first and assigns last, so a failure leaves this memory untouched
            self._check_arrays(arrays)
            self._set_state(arrays)
        except (KeyError, ValueError, IndexError, TypeError) as exc:
            raise MemoryFileError(f"{path}: memory arrays are inconsistent ({exc}); the file is damaged") from None
        self._apply_bounds(path)

    def _apply_bounds(self, path: str | Path) -> None:
        """This run's `max_points` applies to a loaded map too: evict its oldest points, with a warning."""
        from runtime.memory.readout import UpdateStats

        cap = self.config.max_points
        if cap is None or self.store.n_alive <= cap:
            return
        over = self.store.n_alive - cap
        stats = UpdateStats()
        dirty = self._remove_points(self.store.oldest(over), stats)
        self._update_zones(np.array(sorted(dirty), np.int64), stats)
        log.warning("%s: the map holds %d points, this run's [memory] max_points is %d: evicted the %d oldest",
                    path, cap + over, cap, over)

    def _check_arrays(self, st: dict[str, np.ndarray]) -> None:
        d = self.config.feature_dim
        if st["store.features"].ndim != 2 or st["store.features"].shape[1] != d:
            raise ValueError(f"store.features has shape {st['store.features'].shape}, expected [*, {d}]")
        if st["instances.features"].shape[1:] != (d,) or st["zones.features"].shape[1:] != (d,):
            raise ValueError("instance/zone features have the wrong width")


def _difference(theirs: object, mine: object) -> str:
    """The first differing key of two fingerprint parts, or both values when they are not dicts."""
    if isinstance(theirs, dict) and isinstance(mine, dict):
        for key in sorted(set(theirs) | set(mine)):
            if theirs.get(key, "<absent>") != mine.get(key, "<absent>"):
                a, b = theirs.get(key, "<absent>"), mine.get(key, "<absent>")
                return f"{key}: the map has {_short(a)}, this run {_short(b)}"
    return f"the map has {_short(theirs)}, this run {_short(mine)}"


def _short(value: object) -> str:
    text = str(value)
    return text if len(text) <= 80 else text[:77] + "..."
