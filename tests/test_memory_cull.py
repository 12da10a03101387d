"""Frustum culling (paper Eq. 2, reference §3) against a straightforward per-point implementation written here."""

from __future__ import annotations

import math

import numpy as np

from runtime.memory import Memory, MemoryConfig
from runtime.memory.cull import frustum_cull_mask
from tests.test_memory_support import OracleNetworks, make_frame, pose_looking, room_boxes, small_K


def naive_cull(points, T_world_cam, K, depth, far=3.0, noise=0.1):
    """One point at a time: p_c = R^T (p - t); pixel = nearest to K p_c / z; cull iff 0 < z < min(d + noise, far)."""
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3]
    h, w = depth.shape
    out, margin = [], []
    for p in points.astype(np.float64):
        x, y, z = R.T @ (p - t)
        if not z > 0:
            out.append(False)
            margin.append(abs(z))
            continue
        uf, vf = K[0, 0] * x / z + K[0, 2], K[1, 1] * y / z + K[1, 2]
        u, v = int(math.floor(uf + 0.5)), int(math.floor(vf + 0.5))
        edge = min(abs(uf + 0.5 - round(uf + 0.5)), abs(vf + 0.5 - round(vf + 0.5)))
        if not (0 <= u < w and 0 <= v < h):
            out.append(False)
            margin.append(edge)
            continue
        d = float(depth[v, u])
        out.append(d > 0 and z < min(d + noise, far))
        margin.append(min(edge, abs(z - far), abs(z - d - noise)))
    return np.array(out), np.array(margin)


def test_cull_mask_matches_naive_on_random_points_and_holes():
    rng = np.random.default_rng(3)
    K = small_K(160, 120)
    T = pose_looking(0.5, -1.0, 1.2, yaw=0.9, pitch_down=0.15)
    depth = rng.uniform(0.3, 4.0, (120, 160)).astype(np.float32)
    depth[rng.random((120, 160)) < 0.2] = 0.0  # invalid pixels never cull
    cam = T[:3, 3]
    pts = (cam + rng.uniform(-4, 4, (20000, 3))).astype(np.float32)
    got = frustum_cull_mask(pts, T, K, depth)
    want, margin = naive_cull(pts, T, K, depth)
    clear = margin > 1e-4  # float32 vs float64 ties on decision boundaries are not a disagreement
    assert clear.mean() > 0.99
    assert want.sum() > 200  # the case is not vacuous
    np.testing.assert_array_equal(got[clear], want[clear])


def test_invalid_depth_never_culls():
    K = small_K()
    T = pose_looking(0, 0, 1, yaw=0)
    pts = np.array([[1.0, 0.0, 1.0], [2.0, 0.1, 1.0]], np.float32)  # straight ahead, 1 and 2 m
    assert frustum_cull_mask(pts, T, K, np.zeros((120, 160), np.float32)).sum() == 0
    assert frustum_cull_mask(pts, T, K, np.full((120, 160), 5.0, np.float32)).all()
    far = np.array([[3.5, 0.0, 1.0]], np.float32)  # beyond Delta = 3 m: kept although in front of the surface
    assert not frustum_cull_mask(far, T, K, np.full((120, 160), 5.0, np.float32)).any()
    behind = np.array([[1.5, 0.0, 1.0]], np.float32)  # 0.5 m behind the observed surface at 1 m: occluded, kept
    assert not frustum_cull_mask(behind, T, K, np.full((120, 160), 1.0, np.float32)).any()


def test_memory_culls_exactly_the_naive_set_through_its_voxel_index():
    boxes = room_boxes()
    nets = OracleNetworks(32)
    mem = Memory(nets, "paper", MemoryConfig(feature_dim=32, index_voxel_m=0.5))
    rng = np.random.default_rng(5)
    for i in range(12):
        T = pose_looking(rng.uniform(-1, 1), rng.uniform(-1, 1), 1.0, yaw=rng.uniform(0, 2 * math.pi))
        frame = make_frame(boxes, T, i)
        mem.update(frame, np.zeros((576, 32), np.float16), np.zeros((24, 24), np.int64))
    T = pose_looking(0.2, 0.1, 1.0, yaw=0.4)
    frame = make_frame(boxes, T, 99)
    live = np.flatnonzero(mem.store.alive)
    want, _ = naive_cull(mem.store.positions[live], T, frame.K, frame.depth_m)
    before = mem.store.alive.copy()
    stats = mem.update(frame, np.zeros((576, 32), np.float16), np.zeros((24, 24), np.int64))
    assert stats.culled == int(want.sum()) and stats.culled > 50
    inserted = mem.store.seq == mem.frame_count - 1
    removed = np.flatnonzero(before & ~(mem.store.alive & ~inserted))
    np.testing.assert_array_equal(np.sort(removed), np.sort(live[want]))


def test_index_touches_only_points_near_the_view():
    nets = OracleNetworks(8)
    mem = Memory(nets, "paper", MemoryConfig(feature_dim=8))
    rng = np.random.default_rng(0)
    far = rng.uniform([50, 50, 0], [80, 80, 3], (30000, 3)).astype(np.float32)  # 50+ m away from the camera
    near = rng.uniform([0.5, -1, 0], [2.5, 1, 2], (3000, 3)).astype(np.float32)
    for pts in (far, near):
        slots = mem.store.insert(pts, np.zeros(len(pts)), np.zeros(len(pts)), np.zeros((len(pts), 8)), seq=0)
        codes = mem.index.codes_of(pts)
        mem.store.voxel[slots] = codes
        mem.index.insert(slots, codes, pts)
    T = pose_looking(0, 0, 1, yaw=0)
    cand = mem.index.gather(mem.index.frustum_voxels(T, small_K(), 160, 120, 3.0))
    assert cand.size <= 2 * near.shape[0]
    assert np.all(mem.store.positions[cand, 0] < 10)
    # every near point that the frustum can cull is among the candidates
    inview = frustum_cull_mask(near, T, small_K(), np.full((120, 160), 9.0, np.float32))
    assert np.isin(np.flatnonzero(inview) + far.shape[0], cand).all()
