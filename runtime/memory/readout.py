"""What one memory update reports (`UpdateStats`) and what the VLM reads from the memory (`Readout`, agent frame)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from runtime.memory.grid import heading_of


@dataclass
class UpdateStats:
    """What one update did, and how long its stages took (ms)."""

    culled: int = 0
    evicted: int = 0  # oldest points dropped for max_points
    replaced: int = 0  # points dropped for the density bound: newer points of the same voxel took their place
    inserted: int = 0
    segments: int = 0
    merged: int = 0
    created: int = 0
    discarded: int = 0
    background_points: int = 0  # inserted points whose segment is floor/wall/ceiling (issue 18)
    zones_updated: int = 0
    zones_removed: int = 0
    # ms per stage: cull, insert, density, evict, background, grouping, proposals, merges, reencode, zones (each
    # where it ran) and total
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
