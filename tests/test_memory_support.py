"""Helpers for the memory tests (no tests here): a tiny box-world ray caster with ground-truth ids, and networks.

The box world renders exact planar depth and an instance mask for a pinhole camera, so culling and instance tests run
on geometry whose truth is known. `OracleNetworks` encodes a point set as the mean of its features and calls two
2D/3D instances the same when their features agree: fed with one-hot ground-truth ids as patch features, it is the
oracle discriminator ("same GT object = merge").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from runtime.frames.frame import Frame
from runtime.memory.memory import Memory


@dataclass
class Box:
    """Axis-aligned box [lo, hi] in world metres with a ground-truth id (> 0)."""

    gid: int
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


def small_K(width: int = 160, height: int = 120, f: float = 100.0) -> np.ndarray:
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]], dtype=np.float64)


def pose_looking(x: float, y: float, z: float, yaw: float, pitch_down: float = 0.0) -> np.ndarray:
    """T_world_cam of a camera at (x,y,z) facing yaw (CCW from +X, world z up), optionally pitched down."""
    fwd = np.array([math.cos(yaw) * math.cos(pitch_down), math.sin(yaw) * math.cos(pitch_down), -math.sin(pitch_down)])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = np.cross(fwd, right)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, down, fwd, (x, y, z)
    return T


def render(boxes: list[Box], T_world_cam: np.ndarray, K: np.ndarray, width: int, height: int):
    """Planar depth (0 where no box is hit) and GT id mask (0 = nothing) by ray casting the boxes."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1).reshape(-1, 3)
    R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
    dirs = rays_cam @ R.T  # world direction with unit camera z, so the ray parameter t is the planar depth
    best = np.full(dirs.shape[0], np.inf)
    ids = np.zeros(dirs.shape[0], np.int32)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs
        for b in boxes:
            t1 = (np.asarray(b.lo) - o) * inv
            t2 = (np.asarray(b.hi) - o) * inv
            tmin = np.nanmax(np.minimum(t1, t2), axis=1)
            tmax = np.nanmin(np.maximum(t1, t2), axis=1)
            hit = (tmax >= tmin) & (tmin > 1e-6) & (tmin < best)
            best[hit] = tmin[hit]
            ids[hit] = b.gid
    depth = np.where(np.isfinite(best), best, 0.0).astype(np.float32).reshape(height, width)
    return depth, ids.reshape(height, width)


def make_frame(boxes: list[Box], T_world_cam: np.ndarray, index: int = 0, width: int = 160, height: int = 120):
    """A Frame of the box world (rgb encodes the GT id) with its GT instance mask."""
    K = small_K(width, height)
    depth, ids = render(boxes, T_world_cam, K, width, height)
    rgb = np.stack([(ids * 40) % 256, (ids * 90) % 256, (ids * 15) % 256], axis=-1).astype(np.uint8)
    return Frame(rgb=rgb, depth_m=depth, K=K, stamp_s=0.1 * index, depth_scale_m=0.001, T_world_cam=T_world_cam,
                 index=index, source="boxworld", instance_mask=ids)


def cell_labels(frame: Frame, n: int = 24) -> np.ndarray:
    """GT id at each grid cell's centre pixel (the crop of runtime.memory.grid), -1 where nothing was hit."""
    from runtime.memory.grid import GridTransform

    u, v = GridTransform(frame.height, frame.width, n).centre_pixels_px()
    ids = frame.instance_mask[v, u]
    return np.where(ids > 0, ids, -1).astype(np.int64)


def onehot_features(labels: np.ndarray, dim: int) -> np.ndarray:
    """Patch features that carry the GT id: one-hot at index gid % dim (zeros where no label)."""
    flat = labels.reshape(-1)
    out = np.zeros((flat.size, dim), np.float16)
    ok = flat >= 0
    out[np.flatnonzero(ok), flat[ok] % dim] = 1.0
    return out


class OracleNetworks:
    """Mean-of-features encoders and a feature-agreement discriminator (see module docstring)."""

    def __init__(self, feature_dim: int = 32) -> None:
        self.feature_dim = feature_dim
        self.calls = {"encode_instances": 0, "encode_zones": 0, "discriminate": 0}
        self.instance_batches: list[tuple[int, list[int]]] = []  # (padded length, set sizes) of each encoder call

    def fingerprint(self) -> str:
        return f"oracle-{self.feature_dim}"

    @staticmethod
    def _mean(features, mask):
        m = mask.astype(np.float32)[..., None]
        return (features * m).sum(axis=1) / np.maximum(m.sum(axis=1), 1.0)

    def encode_instances(self, features, pos_features, mask):
        self.calls["encode_instances"] += 1
        self.instance_batches.append((mask.shape[1], mask.sum(axis=1).tolist()))
        assert pos_features.shape[-1] == 7 and mask.dtype == bool
        return self._mean(features, mask).astype(np.float32)

    def encode_zones(self, features, pos_features, mask):
        self.calls["encode_zones"] += 1
        assert pos_features.shape[-1] == 4 and mask.dtype == bool
        return self._mean(features, mask).astype(np.float32)

    def discriminate(self, old_features, new_features, delta):
        self.calls["discriminate"] += 1
        a = old_features / np.maximum(np.linalg.norm(old_features, axis=1, keepdims=True), 1e-9)
        b = new_features / np.maximum(np.linalg.norm(new_features, axis=1, keepdims=True), 1e-9)
        same = (a * b).sum(axis=1) > 0.9
        return np.stack([np.where(same, 0.0, 1.0), np.where(same, 1.0, 0.0)], axis=1).astype(np.float32)


class TorchNetworks:
    """`MemoryNetworks` over the torch modules of models/ (tests only; the runtime never imports torch)."""

    def __init__(self, width: int = 64, seed: int = 0) -> None:
        pytest.importorskip("torch", reason="needs the [export] extra")
        import torch

        from models.memory import Dynam3DMemoryNets

        torch.manual_seed(seed)
        self.torch = torch
        self.nets = Dynam3DMemoryNets(width).eval()
        self.feature_dim = width

    def fingerprint(self) -> str:
        return f"torch-random-{self.feature_dim}"

    def _call(self, fn, *arrays):
        torch = self.torch
        with torch.no_grad():
            return fn(*(torch.from_numpy(np.ascontiguousarray(a)) for a in arrays)).numpy().astype(np.float32)

    def encode_instances(self, features, pos_features, mask):
        return self._call(self.nets.encode_instances, features, pos_features, mask)

    def encode_zones(self, features, pos_features, mask):
        return self._call(self.nets.encode_zones, features, pos_features, mask)

    def discriminate(self, old_features, new_features, delta):
        return self._call(self.nets.discriminate, old_features, new_features, delta)


def room_boxes() -> list[Box]:
    """A 6 x 6 m room (walls ids 1-4, floor id 9) with four separated objects (ids 11-14)."""
    t = 0.1
    return [
        Box(9, (-3, -3, -t), (3, 3, 0)),
        Box(1, (-3, -3, 0), (3, -3 + t, 2.5)),
        Box(2, (-3, 3 - t, 0), (3, 3, 2.5)),
        Box(3, (-3, -3, 0), (-3 + t, 3, 2.5)),
        Box(4, (3 - t, -3, 0), (3, 3, 2.5)),
        Box(11, (1.5, 1.5, 0), (2.1, 2.1, 0.8)),
        Box(12, (-2.1, 1.6, 0), (-1.5, 2.2, 0.6)),
        Box(13, (-2.0, -2.1, 0), (-1.4, -1.5, 1.0)),
        Box(14, (1.6, -2.2, 0), (2.2, -1.6, 0.7)),
    ]


def assert_same_state(a: Memory, b: Memory) -> None:
    """Two memories hold the same arrays, bit for bit (dtype and shape included)."""
    sa, sb = a.state(), b.state()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert sa[k].dtype == sb[k].dtype and sa[k].shape == sb[k].shape, k
        np.testing.assert_array_equal(sa[k], sb[k], err_msg=k)
