"""Zone layer rules (reference §5): 2 m cubic cells whose feature is the zone encoder over member instances."""

from __future__ import annotations

import numpy as np

from runtime.memory.index import decode_voxel_codes, voxel_codes
from runtime.memory.layers import RowTable
from runtime.memory.networks import MemoryNetworks
from runtime.norms import row_norms


def cell_codes(positions: np.ndarray, zone_m: float) -> np.ndarray:
    """Zone cell key of positions: floor(p / zone_m) per axis, packed."""
    return voxel_codes(np.floor(np.asarray(positions, np.float64) / zone_m))


def cell_centres(codes: np.ndarray, zone_m: float) -> np.ndarray:
    """Centre of zone cells (floor(p/2)*2 + 1 for 2 m cells)."""
    return ((decode_voxel_codes(codes) + 0.5) * zone_m).astype(np.float32)


def encode_zones(
    networks: MemoryNetworks,
    instances: RowTable,
    member_sets: list[np.ndarray],
    member_positions: list[np.ndarray],
    centres: np.ndarray,
    norm_of_world_position: bool,
) -> np.ndarray:
    """One batched zone-encoder call: tokens a_j + MLP([p_j - z, ||p_j||]) per member instance j.

    `member_positions` are the p_j fed to the encoder (the members' centres, or their cell centres where the
    `reference` profile snaps an existing zone, §11 row 4).
    """
    if not member_sets:
        return np.zeros((0, instances.feature_dim), np.float32)
    sizes = np.fromiter((m.size for m in member_sets), np.int64, len(member_sets))
    b, n_max = sizes.size, int(sizes.max())
    # every zone's members at once (the same values row by row as one zone at a time), laid out by the mask
    p = np.concatenate(member_positions)
    rel = p - np.repeat(np.asarray(centres), sizes, axis=0)
    mask = np.arange(n_max)[None, :] < sizes[:, None]
    feats = np.zeros((b, n_max, instances.feature_dim), np.float32)
    feats[mask] = instances.features[np.concatenate(member_sets)]
    codes = np.empty((p.shape[0], 4), np.float32)
    codes[:, :3] = rel
    codes[:, 3] = row_norms(p if norm_of_world_position else rel)
    pos = np.zeros((b, n_max, 4), np.float32)
    pos[mask] = codes
    out = np.asarray(networks.encode_zones(feats, pos, mask), dtype=np.float32)
    if out.shape != (b, instances.feature_dim):
        raise ValueError(f"zone encoder returned {out.shape}, expected {(b, instances.feature_dim)}")
    return out
