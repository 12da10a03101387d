"""Issue 3 follow-up: one cell <-> pixel definition, points_world(), exact K-NN with a reused tree, lazy members."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.compat import get_compat
from runtime.frames.frame import Frame
from runtime.geometry.crop import CropGeometry
from runtime.memory import Memory, MemoryConfig
from runtime.memory.grid import GridTransform, cell_geometry, memory_pose
from runtime.memory.layers import RowTable
from runtime.memory.proposals import ProposalIndex
from tests.test_memory_support import OracleNetworks, cell_labels, make_frame, onehot_features, pose_looking, room_boxes


@pytest.mark.parametrize("size", [(640, 480), (848, 480), (1280, 720), (480, 640)])
def test_memory_cells_are_the_crop_geometry_cells(size):
    w, h = size
    crop = CropGeometry.for_image(w, h)
    grid = GridTransform.from_crop(crop)
    # the pixel holding each memory cell centre is, for perception, in that very cell
    u, v = grid.centre_pixels_px()
    r, c = crop.full_pixel_to_cell(u, v)
    rr, cc = np.meshgrid(np.arange(24), np.arange(24), indexing="ij")
    np.testing.assert_array_equal(r, rr)
    np.testing.assert_array_equal(c, cc)
    # every pixel of a cell's depth block belongs to that cell for perception, and the blocks tile the crop
    cols, rows = grid.cell_bounds_px()
    inside_c = crop.full_pixel_to_cell(np.arange(w), np.full(w, rows[12]))[1]
    inside_r = crop.full_pixel_to_cell(np.full(h, cols[12]), np.arange(h))[0]
    for k in range(24):
        assert np.all(inside_c[cols[k] : cols[k + 1]] == k) and np.all(inside_r[rows[k] : rows[k + 1]] == k)
    assert np.all(inside_c[: cols[0]] == -1) and np.all(inside_c[cols[24] :] == -1)
    # the cell rays go through the cell centres of perception's grid image: project them with grid_K
    depth = np.full((h, w), 2.0, np.float32)
    K = np.array([[0.8 * w, 0, w / 2 - 0.3], [0, 0.8 * w, h / 2 + 0.2], [0, 0, 1]])
    frame = Frame(rgb=np.zeros((h, w, 3), np.uint8), depth_m=depth, K=K, stamp_s=0, depth_scale_m=0.001,
                  T_world_cam=np.eye(4))
    prof = get_compat("paper")
    geom = cell_geometry(frame, memory_pose(frame, prof), prof, grid)
    p = geom.points_cam.astype(np.float64) @ crop.grid_K(K).T
    np.testing.assert_allclose(p[:, 0] / p[:, 2], cc.reshape(-1), atol=1e-4)
    np.testing.assert_allclose(p[:, 1] / p[:, 2], rr.reshape(-1), atol=1e-4)


def test_grid_at_848x480_follows_the_resize_not_a_square_cut():
    # 848x480 -> CLIP resize to 593x336 (int truncation), crop offset 128: crop x starts at 128 * 848/593 = 183.04
    grid = GridTransform(480, 848)
    u, _ = grid.cell_centres_px()
    assert u[0] == pytest.approx((128 + 7) * 848 / 593 - 0.5, abs=1e-9)
    # the first pixel whose centre (183.5) is inside the crop; a square cut would say 184
    assert grid.cell_bounds_px()[0][0] == 183


def test_memory_update_accepts_perception_crop_geometry():
    nets = OracleNetworks(16)
    boxes = room_boxes()
    frame = make_frame(boxes, pose_looking(0, 0, 1.0, yaw=0.3))
    labels = cell_labels(frame)
    feats = onehot_features(labels, 16)
    a, b = Memory(nets, "paper", MemoryConfig(feature_dim=16)), Memory(nets, "paper", MemoryConfig(feature_dim=16))
    a.update(frame, feats, labels)
    b.update(frame, feats, labels, grid=CropGeometry.for_image(frame.width, frame.height))
    np.testing.assert_array_equal(a.points_world(), b.points_world())


@pytest.mark.parametrize("profile", ["reference", "paper"])
def test_points_world_are_world_positions(profile):
    nets = OracleNetworks(16)
    mem = Memory(nets, profile, MemoryConfig(feature_dim=16))
    boxes = room_boxes()
    heights = [1.0, 1.3]  # the camera height changes between frames: each frame's own drop is undone
    for i, (z, yaw) in enumerate(zip(heights, [0.2, 0.2 + math.pi])):
        frame = make_frame(boxes, pose_looking(0.1, -0.2, z, yaw=yaw, pitch_down=0.4), index=i)  # row 0 sees a wall
        labels = cell_labels(frame)
        mem.update(frame, onehot_features(labels, 16), labels)
    pts = mem.points_world()
    assert pts.dtype == np.float32 and pts.shape == (mem.store.n_alive, 3)
    assert not pts.flags.writeable and mem.points_world() is pts  # cached until the next update
    live = np.flatnonzero(mem.store.alive)
    seq = mem.store.seq[live]
    assert set(seq.tolist()) == {0, 1}
    if profile == "paper":  # independent check: every point lies on a box surface (the renderer's ground truth)
        lo, hi = np.array([b.lo for b in boxes]), np.array([b.hi for b in boxes])
        gap = np.maximum(np.maximum(lo[None] - pts[:, None], pts[:, None] - hi[None]), 0.0)
        assert np.linalg.norm(gap, axis=2).min(axis=1).max() < 0.02
        np.testing.assert_array_equal(pts, mem.store.positions[live])
    else:  # the memory frame had each camera at the floor: its points sit lower by that frame's camera height
        dz = pts[:, 2].astype(np.float64) - mem.store.positions[live, 2]
        for i, z in enumerate(heights):
            np.testing.assert_allclose(dz[seq == i], z, atol=1e-5)
    frame = make_frame(boxes, pose_looking(0.1, -0.2, 1.0, yaw=1.7), index=2)
    labels = cell_labels(frame)
    mem.update(frame, onehot_features(labels, 16), labels)
    assert mem.points_world() is not pts and mem.points_world().shape == (mem.store.n_alive, 3)


def _brute_knn(table: RowTable, q: np.ndarray, k: int) -> np.ndarray:
    rows = np.flatnonzero(table.alive)
    d2 = ((table.positions[rows].astype(np.float64)[None] - q[:, None]) ** 2).sum(axis=2)
    order = np.lexsort((np.broadcast_to(rows, d2.shape), d2), axis=1)[:, : min(k, rows.size)]
    return rows[order]


def test_proposals_equal_brute_force_through_creates_deletes_moves_and_rebuilds():
    rng = np.random.default_rng(3)
    table = RowTable(4)
    index = ProposalIndex(min_rebuild=20, rebuild_fraction=0.1, brute_force_below=0)  # the tree from the start
    for _ in range(300):
        table.create(np.zeros(4), rng.uniform(-20, 20, 3), np.zeros(0, np.int64), 0)
    for _step in range(60):
        for _ in range(rng.integers(0, 8)):
            table.create(np.zeros(4), rng.uniform(-20, 20, 3), np.zeros(0, np.int64), 0)
        live = np.flatnonzero(table.alive)
        for r in rng.choice(live, size=rng.integers(0, 5), replace=False).tolist():
            table.delete(r)
        live = np.flatnonzero(table.alive)
        moved = rng.choice(live, size=rng.integers(0, 5), replace=False).tolist()
        table.positions[moved] += rng.normal(0, 3, (len(moved), 3)).astype(np.float32)
        table.mark_moved(moved)
        q = rng.uniform(-22, 22, (9, 3))
        for k in (1, 2, 5):
            np.testing.assert_array_equal(index.query(table, q, k), _brute_knn(table, q, k))
    assert index.rebuilds > 1  # the tree was reused between frames and rebuilt now and then, not every query
    assert index.rebuilds < 30


def test_proposals_equal_brute_force_while_many_rows_changed_since_the_tree():
    """Most rows moved since the tree was built (the paper profile re-encodes dozens a frame): every live row is
    ranked directly then, and the answer is still the brute-force one, at k above and below the changed share."""
    rng = np.random.default_rng(5)
    table = RowTable(4)
    # the tree from the start, never rebuilt after the first query
    index = ProposalIndex(min_rebuild=10_000, rebuild_fraction=10.0, brute_force_below=0)
    for _ in range(400):
        table.create(np.zeros(4), rng.uniform(-10, 10, 3), np.zeros(0, np.int64), 0)
    q = rng.uniform(-11, 11, (9, 3))
    np.testing.assert_array_equal(index.query(table, q, 2), _brute_knn(table, q, 2))
    for _step in range(6):
        moved = rng.choice(np.flatnonzero(table.alive), size=25, replace=False).tolist()
        table.positions[moved] += rng.normal(0, 2, (len(moved), 3)).astype(np.float32)
        table.mark_moved(moved)
        for k in (1, 2, 7):
            np.testing.assert_array_equal(index.query(table, q, k), _brute_knn(table, q, k))
    assert index.rebuilds == 1 and len(index._dirty) * 10 > len(table)  # the direct ranking answered the last ones


@pytest.mark.parametrize("brute_force_below", [0, 30])
def test_proposals_equal_brute_force_with_tied_distances_as_the_map_grows(brute_force_below):
    """Several rows at the same place: the tree alone picks among them arbitrarily; the answer must still be the
    lowest rows (0 = the tree from the first row on, 30 = brute force until the map outgrows it)."""
    rng = np.random.default_rng(4)
    table = RowTable(4)
    index = ProposalIndex(min_rebuild=8, rebuild_fraction=0.1, brute_force_below=brute_force_below)
    spot = rng.uniform(-5, 5, 3)
    for step in range(70):  # from 1 row past 30 (the tree takes over) with deletes, moves and tied positions
        where = spot if step % 7 == 0 else rng.uniform(-5, 5, 3)  # every 7th row at the same place: distance ties
        table.create(np.zeros(4), where, np.zeros(0, np.int64), 0)
        live = np.flatnonzero(table.alive)
        if step % 5 == 4:
            table.delete(int(rng.choice(live)))
        if step % 3 == 2:
            r = int(rng.choice(np.flatnonzero(table.alive)))
            table.positions[r] += rng.normal(0, 1, 3).astype(np.float32)
            table.mark_moved([r])
        q = np.vstack([rng.uniform(-6, 6, (4, 3)), spot[None]])
        for k in (1, 2, 4):
            np.testing.assert_array_equal(index.query(table, q, k), _brute_knn(table, q, k), err_msg=f"step {step}")
    assert len(table) > 30


def test_members_stay_exact_when_a_cull_touches_many_instances():
    nets = OracleNetworks(8)
    mem = Memory(nets, "reference", MemoryConfig(feature_dim=8))
    rng = np.random.default_rng(0)
    pts = rng.uniform([0.5, -1.5, 0.0], [4.0, 1.5, 2.0], (6000, 3)).astype(np.float32)
    slots = mem.store.insert(pts, np.zeros(6000), np.zeros(6000), np.zeros((6000, 8)), seq=-1)
    codes = mem.index.codes_of(pts)
    mem.store.voxel[slots] = codes
    mem.index.insert(slots, codes, pts)
    for s in np.array_split(slots, 300):  # 300 instances whose points are spread over the whole view
        mem.store.instance[s] = mem.instances.create(np.zeros(8), pts[s].mean(axis=0), s, 0)
    T = pose_looking(0, 0, 1.0, yaw=0.0)
    K = np.array([[100.0, 0, 79.5], [0, 100.0, 59.5], [0, 0, 1]])
    frame = Frame(rgb=np.zeros((120, 160, 3), np.uint8), depth_m=np.full((120, 160), 2.5, np.float32), K=K,
                  stamp_s=0, depth_scale_m=0.001, T_world_cam=T)
    stats = mem.update(frame, np.zeros((576, 8)), np.full((24, 24), -1))
    assert stats.culled > 500
    for r in np.flatnonzero(mem.instances.alive).tolist():
        want = slots[np.isin(slots, np.flatnonzero(mem.store.alive)) & (mem.store.instance[slots] == r)]
        got = mem.instances.members[r]
        np.testing.assert_array_equal(got, want[np.isin(want, got)])  # order kept
        assert got.size == want.size == mem.instances.members.count[r]
    assert stats.discarded == 300 - len(mem.instances)
    assert math.isclose(len(mem.instances), int(mem.instances.alive.sum()))
