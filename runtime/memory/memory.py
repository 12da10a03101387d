"""`Memory`: the dynamic layered 3D memory (paper §3.1): patch points, 3D instances and zones, updated per frame.

One `update` (reference §1.2 steps 4-5): frustum-cull stored points with the frame's full-resolution depth, evict
the oldest points if over capacity, insert the frame's grid cells, encode its 2D instances in one batched call, merge
them into the K nearest 3D instances the discriminator accepts or create new ones, then refresh the zones of the
cells the frame touched. All positions live in the "memory frame": the world frame, shifted so the camera sits at
floor height when the profile drops the camera height (reference §2.1).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from runtime.compat import CompatProfile, get_compat
from runtime.errors import ConfigError, FrameError
from runtime.frames.frame import Frame
from runtime.geometry.crop import CropGeometry
from runtime.half import to_float16
from runtime.memory.config import RUNTIME_BOUNDS, MemoryConfig
from runtime.memory.cull import frustum_cull_mask
from runtime.memory.frame_geometry import grid_for, prepare_frame_geometry, prepared_frame_geometry
from runtime.memory.grid import CellGeometry, GridTransform, cell_geometry, heading_of, memory_pose
from runtime.memory.index import VoxelIndex
from runtime.memory.instances import centre_of, decide_merges, encode_point_sets
from runtime.memory.layers import RowTable
from runtime.memory.networks import MemoryNetworks, network_fingerprint
from runtime.memory.proposals import ProposalIndex
from runtime.memory.store import PatchStore
from runtime.memory.zones import cell_centres, cell_codes, encode_zones
from runtime.norms import row_norms

log = logging.getLogger(__name__)


@dataclass
class UpdateStats:
    """What one update did, and how long its stages took (ms)."""

    culled: int = 0
    evicted: int = 0
    inserted: int = 0
    segments: int = 0
    merged: int = 0
    created: int = 0
    discarded: int = 0
    zones_updated: int = 0
    zones_removed: int = 0
    stage_ms: dict[str, float] = field(default_factory=dict)


@dataclass
class Readout:
    """The memory as the VLM sees it (reference §7.2): positions in the agent frame (x right, y forward, z up).

    Rows are in creation order (the reference's dict insertion order), filtered by distance to the agent.
    """

    instance_ids: np.ndarray
    instance_features: np.ndarray
    instance_positions: np.ndarray
    zone_ids: np.ndarray
    zone_features: np.ndarray
    zone_positions: np.ndarray


def agent_frame(points: np.ndarray, T_mem_cam: np.ndarray) -> np.ndarray:
    """rel = R(-h)(p - cam): (right, forward, up) of the camera's heading h, at the camera (reference §7.2)."""
    h = heading_of(T_mem_cam)
    q = np.asarray(points, np.float64) - T_mem_cam[:3, 3]
    c, s = math.cos(h), math.sin(h)
    rel = np.stack([q[:, 0] * c + q[:, 1] * s, -q[:, 0] * s + q[:, 1] * c, q[:, 2]], axis=1)
    return rel.astype(np.float32)


class Memory:
    """The layered memory. `networks` implements `MemoryNetworks`; `profile` is a compat profile or its name."""

    def __init__(
        self,
        networks: MemoryNetworks,
        profile: CompatProfile | str = "reference",
        config: MemoryConfig | None = None,
    ) -> None:
        self.networks = networks
        self.compat = get_compat(profile) if isinstance(profile, str) else profile
        self.config = config or MemoryConfig(feature_dim=int(networks.feature_dim))
        if int(networks.feature_dim) != self.config.feature_dim:
            raise ConfigError(
                f"memory.feature_dim is {self.config.feature_dim} but the networks are {networks.feature_dim} wide; "
                "set feature_dim to the build's feature_dim"
            )
        self._reset_state()

    def _reset_state(self) -> None:
        d = self.config.feature_dim
        self.store = PatchStore(d, self.config.initial_capacity)
        self.index = VoxelIndex(self.config.index_voxel_m)
        self.instances = RowTable(d)
        self.instances.members.keep = self._owned_members
        self.zones = RowTable(d)
        self.proposals = ProposalIndex()
        self.zone_of_cell: dict[int, int] = {}
        self.frame_count = 0
        self.trajectory = np.zeros((0, 3), np.float32)
        self.world_dz = np.zeros(0, np.float64)  # per frame: world z - memory z of the camera (dropped height)
        self.last_pose: np.ndarray | None = None
        self.last_geometry: CellGeometry | None = None
        self._points_world: np.ndarray | None = None

    # ------------------------------------------------------------------------------------------ update
    def prepare(self, frame: Frame) -> Frame:
        """Make the frame's cell geometry and depth summary ahead of its update (for a reader thread; reads only
        the fixed profile and config, never the memory's contents). See `frame_geometry`."""
        return prepare_frame_geometry(frame, self.compat, self.config.floor_z_m, self.config.grid_size)

    def update(
        self,
        frame: Frame,
        patch_features: np.ndarray,
        segments: np.ndarray,
        grid: GridTransform | CropGeometry | None = None,
    ) -> UpdateStats:
        """Cull, insert and re-group one frame. `patch_features` [n*n,D] or [n,n,D]; `segments` [n,n] int labels.

        Cells with label < 0 or without valid depth are not stored. Raises `FrameError` on wrong shapes or no pose.
        `grid` is the frame's crop geometry (perception's `CropGeometry` or a `GridTransform`); by default the one
        of the frame's size, which is what perception uses.
        """
        n = self.config.grid_size
        c = n * n
        d = self.config.feature_dim
        feats = np.asarray(patch_features)
        if feats.shape in ((n, n, d), (c, d)):
            feats = feats.reshape(c, d)
        else:
            raise FrameError(f"patch features must be [{c},{d}] or [{n},{n},{d}], got {feats.shape}")
        labels = np.asarray(segments)
        if labels.shape != (n, n) or not np.issubdtype(labels.dtype, np.integer):
            raise FrameError(f"segment map must be an integer [{n},{n}] array, got {labels.dtype} {labels.shape}")
        T = memory_pose(frame, self.compat, self.config.floor_z_m)
        stats = UpdateStats()
        t0 = time.perf_counter()

        # 1. frustum culling before insertion (reference §3; "do not change the order"). A point can only be culled
        # in front of depth + noise, so the farthest valid depth bounds the voxels to look at.
        cfg = self.config
        far_m = min(cfg.cull_far_m, frame.depth_stats().max_m + cfg.cull_noise_m)
        if far_m > cfg.cull_near_m:
            cand, cand_pos = self.index.gather_with_positions(
                self.index.frustum_voxels(T, frame.K, frame.width, frame.height, far_m)
            )
        else:
            cand, cand_pos = np.zeros(0, np.int64), np.zeros((0, 3), np.float32)
        hit = frustum_cull_mask(
            cand_pos, T, frame.K, frame.depth_m, far_m=cfg.cull_far_m, noise_m=cfg.cull_noise_m, near_m=cfg.cull_near_m
        )
        culled = cand[hit]
        stats.culled = int(culled.size)
        dirty_cells = self._remove_points(culled, stats)
        t1 = time.perf_counter()

        # 2. the frame's cells (back-projected ahead by a reader thread where one ran `prepare`)
        if isinstance(grid, CropGeometry):
            grid = GridTransform.from_crop(grid)
        grid = grid or grid_for(frame.height, frame.width, n)
        geom = prepared_frame_geometry(frame, T, self.compat, cfg.floor_z_m, grid)
        if geom is None:
            geom = cell_geometry(frame, T, self.compat, grid)
        flat_labels = labels.reshape(-1)
        keep = np.flatnonzero(geom.valid & (flat_labels >= 0))
        if self.config.max_points is not None:
            over = self.store.n_alive + keep.size - self.config.max_points
            if over > 0:
                evicted = self.store.oldest(over)
                stats.evicted = int(evicted.size)
                dirty_cells |= self._remove_points(evicted, stats)
        slots = self.store.insert(
            geom.points_mem[keep], geom.theta[keep], geom.scale_m[keep], to_float16(feats[keep]),
            seq=self.frame_count,
        )
        positions = self.store.positions[slots]
        codes = self.index.codes_of(positions)
        self.store.voxel[slots] = codes
        self.index.insert(slots, codes, positions)
        stats.inserted = int(slots.size)
        t2 = time.perf_counter()

        # 3. 2D instances of this frame -> merge or create (reference §4.2-§4.4)
        frame_cells = self._group_segments(flat_labels[keep], slots, stats)
        t3 = time.perf_counter()

        # 4. zones of the cells this frame touched (+ cells changed by culling in the paper profile)
        self._update_zones(np.union1d(frame_cells, np.array(sorted(dirty_cells), np.int64)), stats)
        t4 = time.perf_counter()

        self.frame_count += 1
        self.trajectory = np.vstack([self.trajectory, T[:3, 3].astype(np.float32)[None]])
        self.world_dz = np.append(self.world_dz, float(frame.T_world_cam[2, 3]) - float(T[2, 3]))
        self._points_world = None
        self.last_pose = T
        self.last_geometry = geom
        stats.stage_ms = {
            "cull": 1e3 * (t1 - t0), "insert": 1e3 * (t2 - t1), "instances": 1e3 * (t3 - t2), "zones": 1e3 * (t4 - t3)
        }
        return stats

    def _group_segments(self, labels: np.ndarray, slots: np.ndarray, stats: UpdateStats) -> np.ndarray:
        """Encode the frame's segments, decide merges, apply them; returns the zone cells of the segment centres."""
        if slots.size == 0:
            return np.zeros(0, np.int64)
        uniq, inv = np.unique(labels, return_inverse=True)
        order = np.argsort(inv, kind="stable")  # raster order within a segment
        bounds = np.searchsorted(inv[order], np.arange(uniq.size + 1))
        sets = [slots[order[bounds[g] : bounds[g + 1]]] for g in range(uniq.size)]
        centres = np.stack([centre_of(self.store, s) for s in sets])
        stats.segments = len(sets)
        prof, cfg = self.compat, self.config
        a = encode_point_sets(self.networks, self.store, sets, centres, prof.norm_of_world_position)
        targets = decide_merges(self.networks, self.instances, a, centres, prof.num_merge_proposals, self.proposals)
        touched: list[int] = []
        codes = cell_codes(centres, cfg.zone_size_m)  # every centre's zone cell in one call
        cells = codes.tolist()
        for g, s in enumerate(sets):
            t = int(targets[g])
            if t < 0:
                r = self.instances.create(a[g], centres[g], s, cells[g])
                self.store.instance[s] = r
                stats.created += 1
            else:
                self.instances.members[t] = np.concatenate([self.instances.members[t], s])
                self.store.instance[s] = t
                if t not in touched:
                    touched.append(t)
                stats.merged += 1
        self._reencode(touched)
        return np.unique(codes)

    def _reencode(self, rows: list[int]) -> list[int]:
        """Re-centre and re-encode instances from all their member points (one batched call); returns old cells."""
        if not rows:
            return []
        inst = self.instances
        sets = [inst.members[r] for r in rows]
        centres = np.stack([centre_of(self.store, s) for s in sets])
        feats = encode_point_sets(
            self.networks, self.store, sets, centres, self.compat.norm_of_world_position,
            self.config.max_points_per_encoding,
        )
        old_cells = [int(inst.cell[r]) for r in rows]
        new_cells = cell_codes(centres, self.config.zone_size_m)
        for i, r in enumerate(rows):
            inst.features[r] = feats[i]
            inst.positions[r] = centres[i]
            inst.set_cell(r, int(new_cells[i]))
        inst.mark_moved(rows)
        return old_cells

    def _remove_points(self, slots: np.ndarray, stats: UpdateStats) -> set[int]:
        """Drop points (culled or evicted) and update their instances/zones; returns zone cells to refresh.

        Owners only get their live counts lowered (their member arrays are filtered lazily on the next read), so the
        cost does not grow with the number of instances a cull touches.
        """
        dirty: set[int] = set()
        if slots.size == 0:
            return dirty
        store, inst = self.store, self.instances
        owners = store.instance[slots]
        codes = store.voxel[slots]
        store.release(slots)
        self.index.remove_dead(codes, store.alive)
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
        if self.compat.reencode_on_partial_cull and partial.size:
            rows = partial.tolist()
            old_cells = self._reencode(rows)
            dirty.update(old_cells)
            dirty.update(int(inst.cell[r]) for r in rows)
        return dirty

    def _owned_members(self, r: int, members: np.ndarray) -> np.ndarray:
        """The members of instance r that still belong to it (lazy filter of `MemberLists`)."""
        return members[self.store.instance[members] == r]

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
        todo: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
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
                centre = positions.astype(np.float64).mean(axis=0).astype(np.float32)
            todo.append((cell, members, positions, centre))
        if not todo:
            return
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

    # ------------------------------------------------------------------------------------------ read-out
    def points_world(self) -> np.ndarray:
        """[N,3] float32 positions of the live patch points in the world frame of the frames' `T_world_cam`.

        That is the memory frame moved back up by the camera height the profile dropped (`drop_camera_height`,
        per inserting frame), so an obstacle gate can use them with `T_world_base`; in the paper profile the two
        frames are the same. Cost: one gather of the live rows (12 bytes per point, a few ms at 1e6 points),
        done at most once per update: the array is cached (read-only) until the next update or load.
        """
        if self._points_world is None:
            live = np.flatnonzero(self.store.alive[: self.store.high_water])
            pts = self.store.positions[live]
            if self.world_dz.size and np.any(self.world_dz != 0):
                seq = self.store.seq[live]
                from_frames = (seq >= 0) & (seq < self.world_dz.size)
                pts[from_frames, 2] += self.world_dz[seq[from_frames]].astype(np.float32)
            pts.setflags(write=False)
            self._points_world = pts
        return self._points_world

    def readout(self, frame: Frame | None = None) -> Readout:
        """Instances within 5 m and zones within 100 m of the agent, in the agent frame (reference §7.2).

        The agent is the camera of `frame` (mapped into the memory frame) or, by default, of the last update.
        """
        if frame is not None:
            T = memory_pose(frame, self.compat, self.config.floor_z_m)
        elif self.last_pose is not None:
            T = self.last_pose
        else:
            T = np.eye(4)
        out = []
        for table, radius in ((self.instances, self.config.instance_radius_m), (self.zones, self.config.zone_radius_m)):
            rows = table.live_rows()
            rel = agent_frame(table.positions[rows], T) if rows.size else np.zeros((0, 3), np.float32)
            near = row_norms(rel) <= radius
            out += [rows[near], table.features[rows[near]].copy(), rel[near]]
        return Readout(*out)

    # ------------------------------------------------------------------------------------------ persistence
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
