"""`Memory`: the dynamic layered 3D memory (paper §3.1): patch points, 3D instances and zones, updated per frame.

One `update` (reference §1.2 steps 4-5): frustum-cull stored points with the frame's full-resolution depth, evict
the oldest points if over capacity, insert the frame's grid cells, encode its 2D instances in one batched call, merge
them into the K nearest 3D instances the discriminator accepts or create new ones, then refresh the zones of the
cells the frame touched. All positions live in the "memory frame": the world frame, shifted so the camera sits at
floor height when the profile drops the camera height (reference §2.1). What follows a loss of points (removal from
instances and zones, re-encoding, zone refresh) is in `upkeep.py`; `UpdateStats.stage_ms` times each stage.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from runtime.compat import CompatProfile, get_compat
from runtime.errors import ConfigError, FrameError
from runtime.frames.frame import Frame
from runtime.geometry.crop import CropGeometry
from runtime.memory.background import background_of
from runtime.memory.config import MemoryConfig
from runtime.memory.cull import GATHER_MARGIN_PX, frustum_cull_mask
from runtime.memory.density import superseded_in_index
from runtime.memory.frame_geometry import grid_for, prepare_frame_geometry, prepared_frame_geometry
from runtime.memory.grid import CellGeometry, GridTransform, cell_geometry, memory_pose
from runtime.memory.index import NO_RECORDS, VoxelIndex, split_records
from runtime.memory.instances import centres_of, decide_merges, encode_point_sets
from runtime.memory.layers import RowTable
from runtime.memory.networks import MemoryNetworks, instance_feature_dtype
from runtime.memory.proposals import ProposalIndex
from runtime.memory.readout import Readout, UpdateStats, agent_frame
from runtime.memory.scratch import EncodeScratch
from runtime.memory.snapshot import MemorySnapshot
from runtime.memory.store import PatchStore
from runtime.memory.upkeep import PointUpkeep
from runtime.memory.zones import cell_codes
from runtime.norms import row_norms

__all__ = ["Memory", "Readout", "UpdateStats", "agent_frame"]

log = logging.getLogger(__name__)

class Memory(PointUpkeep, MemorySnapshot):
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
        self._stage_ms: dict[str, float] = {}
        self._encode_scratch = EncodeScratch()

    def warm_up(self) -> None:
        """Run the instance encoder once at its largest call (`max_points_per_encoding` points), before the robot
        moves: onnxruntime's arena then holds the largest call's scratch from the start, so the resident size is
        known at start-up and does not step up when the first instance reaches the cap an hour into a run. Without
        a cap there is no largest call, and nothing is run."""
        cap = self.config.max_points_per_encoding
        if cap is None:
            return
        d = self.config.feature_dim
        self.networks.encode_instances(np.zeros((1, cap, d), instance_feature_dtype(self.networks)),
                                       np.zeros((1, cap, 7), np.float32),
                                       np.ones((1, cap), bool))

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
        self._stage_ms = stats.stage_ms
        t0 = time.perf_counter()

        stale: set[int] = set()  # instances that lost some points in steps 1-2, re-encoded with step 3's merges
        dirty_cells = self._cull(frame, T, stats, stale)  # 1. cull (reference §3)
        self._lap("cull", t0)
        slots, flat_labels, keep, geom = self._insert(frame, T, feats, labels, grid, stats, dirty_cells, stale)  # 2.
        stale = {r for r in stale if self.instances.alive[r]}

        # 3. 2D instances of this frame -> merge or create (reference §4.2-§4.4)
        dz = float(frame.T_world_cam[2, 3]) - float(T[2, 3])
        frame_cells = self._group_segments(flat_labels[keep], slots, stats, dz, float(frame.T_world_cam[2, 3]),
                                           stale, dirty_cells)

        # 4. zones of the cells this frame touched (+ cells changed by culling in the paper profile)
        t = time.perf_counter()
        self._update_zones(np.union1d(frame_cells, np.array(sorted(dirty_cells), np.int64)), stats)
        self._lap("zones", t)

        self.frame_count += 1
        self.trajectory = np.vstack([self.trajectory, T[:3, 3].astype(np.float32)[None]])
        self.world_dz = np.append(self.world_dz, dz)
        self._points_world = None
        self.last_pose = T
        self.last_geometry = geom
        stats.stage_ms["total"] = 1e3 * (time.perf_counter() - t0)
        return stats

    def _cull(self, frame: Frame, T: np.ndarray, stats: UpdateStats, stale: set[int]) -> set[int]:
        """Step 1: frustum culling before insertion (reference §3; "do not change the order"); returns zone cells.
        Instances the profile re-encodes after a partial cull go to `stale` (re-encoded once, in step 3).

        A point can only be culled in front of depth + noise, so the farthest valid depth bounds the voxels to look at.
        """
        cfg = self.config
        far_m = min(cfg.cull_far_m, frame.depth_stats().max_m + cfg.cull_noise_m)
        if far_m > cfg.cull_near_m:
            gathered = self.index.gather_records(
                self.index.frustum_voxels(
                    T, frame.K, frame.width, frame.height, far_m, GATHER_MARGIN_PX[self.compat.cull_trunc_pixels]
                )
            )
        else:
            gathered = NO_RECORDS
        cand, cand_pos = split_records(gathered[2])
        prof = self.compat
        hit = frustum_cull_mask(
            cand_pos, T, frame.K, frame.depth_m, far_m=cfg.cull_far_m, noise_m=cfg.cull_noise_m, near_m=cfg.cull_near_m,
            trunc_pixels=prof.cull_trunc_pixels, far_inclusive=prof.cull_far_inclusive, fill_holes=prof.cull_fill_holes,
        )
        culled = cand[hit]
        stats.culled = int(culled.size)
        return self._remove_points(culled, stats, stale, (gathered, ~hit))

    def _insert(
        self,
        frame: Frame,
        T: np.ndarray,
        feats: np.ndarray,
        labels: np.ndarray,
        grid: GridTransform | CropGeometry | None,
        stats: UpdateStats,
        dirty_cells: set[int],
        stale: set[int],
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, CellGeometry]:
        """Step 2: drop what the new cells supersede (density bound) and evict over capacity (both adding to
        `dirty_cells`), store the frame's valid labelled cells. Instances that lose some points are added to
        `stale` (the profile re-encodes them in step 3, in one call with the instances it merges into).

        The cells are back-projected ahead by a reader thread where one ran `prepare`.
        """
        cfg = self.config
        t = time.perf_counter()
        if isinstance(grid, CropGeometry):
            grid = grid_for(grid.height, grid.width, grid.grid, grid.crop_size)  # = GridTransform.from_crop, cached
        grid = grid or grid_for(frame.height, frame.width, cfg.grid_size)
        geom = prepared_frame_geometry(frame, T, self.compat, cfg.floor_z_m, grid)
        if geom is None:
            geom = cell_geometry(frame, T, self.compat, grid)
        flat_labels = labels.reshape(-1)
        keep = np.flatnonzero(geom.valid & (flat_labels >= 0))
        t = self._lap("insert", t)
        new_positions = np.take(geom.points_mem, keep, axis=0)  # = points_mem[keep] (faster on small rows)
        codes = self.index.codes_of(new_positions)  # = the codes of the stored copies (the same float32 values)
        order = np.argsort(codes, kind="stable")  # one sort for the density bound's voxels and the index's insert
        if cfg.max_points_per_voxel is not None:
            sc = codes[order]
            voxels = sc[np.flatnonzero(np.concatenate(([True], sc[1:] != sc[:-1])))] if sc.size else sc
            replaced, gathered, kept = superseded_in_index(self.store, self.index, new_positions, cfg.density_voxel_m,
                                                           cfg.max_points_per_voxel, codes, voxels)
            stats.replaced = int(replaced.size)
            dirty_cells |= self._remove_points(replaced, stats, stale, (gathered, kept))
            t = self._lap("density", t)
        if self.config.max_points is not None:
            over = self.store.n_alive + keep.size - self.config.max_points
            if over > 0:
                evicted = self.store.oldest(over)
                stats.evicted = int(evicted.size)
                dirty_cells |= self._remove_points(evicted, stats, stale)
            t = self._lap("evict", t)
        slots = self.store.insert(new_positions, geom.theta[keep], geom.scale_m[keep], feats, seq=self.frame_count,
                                  feature_rows=keep)  # = to_float16(feats[keep]), written into the slots directly
        self.store.voxel[slots] = codes
        self.index.insert(slots, codes, new_positions, order)
        stats.inserted = int(slots.size)
        self._lap("insert", t)
        return slots, flat_labels, keep, geom

    def _group_segments(
        self, labels: np.ndarray, slots: np.ndarray, stats: UpdateStats, dz: float, cam_z_world: float,
        stale: set[int], dirty_cells: set[int],
    ) -> np.ndarray:
        """Encode the frame's segments, decide merges, apply them, and re-encode the merged and the `stale`
        instances in one call (their old and new zone cells go to `dirty_cells`); returns the zone cells of the
        segment centres.

        Floor/wall/ceiling segments (`background.py`) are flagged per point; the `paper` profile keeps them out of
        the instance layer (their points stay stored, for culling and the obstacle gate), `reference` keeps them.
        """
        if slots.size == 0:
            self._reencode_stale(sorted(stale), dirty_cells)
            return np.zeros(0, np.int64)
        t = time.perf_counter()
        uniq, inv = np.unique(labels, return_inverse=True)
        order = np.argsort(inv, kind="stable")  # raster order within a segment
        bounds = np.searchsorted(inv[order], np.arange(uniq.size + 1))
        ordered = slots[order]
        sets = [ordered[bounds[g] : bounds[g + 1]] for g in range(uniq.size)]
        stats.segments = len(sets)
        t = self._lap("grouping", t)
        bg = background_of(np.take(self.store.positions, ordered, axis=0), np.diff(bounds), dz, cam_z_world,
                           self.config.floor_z_m)
        for g in np.flatnonzero(bg).tolist():
            self.store.background[sets[g]] = True
            stats.background_points += int(sets[g].size)
        if self.compat.background == "drop":
            sets = [s for g, s in enumerate(sets) if not bg[g]]
        t = self._lap("background", t)
        if not sets:
            self._reencode_stale(sorted(stale), dirty_cells)
            return np.zeros(0, np.int64)
        centres = centres_of(self.store, sets)
        prof, cfg = self.compat, self.config
        a = encode_point_sets(self.networks, self.store, sets, centres, prof.norm_of_world_position,
                              scratch=self._encode_scratch)
        t = self._lap("grouping", t)
        targets = decide_merges(
            self.networks, self.instances, a, centres, prof.num_merge_proposals, self.proposals,
            prof.merge_max_distance_m,
        )
        t = self._lap("proposals", t)
        touched: list[int] = []
        codes = cell_codes(centres, cfg.zone_size_m)  # every centre's zone cell in one call
        cells = codes.tolist()
        for g, s in enumerate(sets):
            target = int(targets[g])
            if target < 0:
                r = self.instances.create(a[g], centres[g], s, cells[g])
                self.store.instance[s] = r
                stats.created += 1
            else:
                self.instances.members[target] = np.concatenate([self.instances.members[target], s])
                self.store.instance[s] = target
                if target not in touched:
                    touched.append(target)
                stats.merged += 1
        self._lap("merges", t)
        self._reencode(touched + sorted(stale.difference(touched)), dirty_cells, stale)
        return np.unique(codes)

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
