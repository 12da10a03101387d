"""`MemoryConfig`: every constant of the layered memory (reference §9), validated so a bad value fails at start-up."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from runtime.errors import ConfigError


@dataclass(frozen=True)
class MemoryConfig:
    """Constants of the memory; defaults are the public code's (dynam3d-reference.md §9).

    `max_points` bounds a lifelong map: when an insertion would exceed it, the oldest stored points (by insertion
    frame) are evicted first and their instances/zones updated as if culled. `None` means unbounded.
    `max_points_per_encoding` optionally caps how many member points an instance re-encoding sees (evenly strided
    subsample); the reference has no cap (None). `max_points_per_voxel` optionally bounds the stored points per
    cube of `density_voxel_m` (the newest kept, see `runtime.memory.density`), so a map of a bounded space stops
    growing; the reference has no bound (None).
    """

    feature_dim: int = 768
    grid_size: int = 24
    cull_near_m: float = 0.0
    cull_far_m: float = 3.0
    cull_noise_m: float = 0.1
    zone_size_m: float = 2.0
    instance_radius_m: float = 5.0
    zone_radius_m: float = 100.0
    index_voxel_m: float = 0.5
    max_points: int | None = None
    max_points_per_encoding: int | None = None
    max_points_per_voxel: int | None = None
    density_voxel_m: float = 0.25
    floor_z_m: float = 0.0
    initial_capacity: int = 4096

    def __post_init__(self) -> None:
        if self.feature_dim <= 0:
            raise ConfigError(f"memory.feature_dim must be > 0 (the build's feature width), got {self.feature_dim}")
        if self.grid_size <= 0:
            raise ConfigError(f"memory.grid_size must be > 0 (24 for CLIP ViT-L/14@336), got {self.grid_size}")
        if not 0.0 <= self.cull_near_m < self.cull_far_m:
            raise ConfigError(
                f"memory.cull_near_m ({self.cull_near_m}) must be >= 0 and below cull_far_m ({self.cull_far_m})"
            )
        if self.cull_noise_m < 0:
            raise ConfigError(f"memory.cull_noise_m must be >= 0 (reference 0.1 m), got {self.cull_noise_m}")
        for name in ("zone_size_m", "instance_radius_m", "zone_radius_m", "index_voxel_m", "density_voxel_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"memory.{name} must be > 0, got {getattr(self, name)}")
        if self.max_points is not None and self.max_points < self.grid_size**2:
            raise ConfigError(
                f"memory.max_points must be None or at least one frame of cells ({self.grid_size**2}), "
                f"got {self.max_points}"
            )
        if self.max_points_per_encoding is not None and self.max_points_per_encoding < 1:
            cap = self.max_points_per_encoding
            raise ConfigError(f"memory.max_points_per_encoding must be None or >= 1, got {cap}")
        if self.max_points_per_voxel is not None and not 1 <= self.max_points_per_voxel <= 2**31 - 1:
            raise ConfigError(f"memory.max_points_per_voxel must be None or >= 1 (and below 2^31), "
                              f"got {self.max_points_per_voxel}")
        if self.density_voxel_m < 0.01:  # finer than the depth noise of a D435i at 1 m, and past the voxel keys' range
            raise ConfigError(f"memory.density_voxel_m must be at least 0.01 m, got {self.density_voxel_m}")
        ratio = self.index_voxel_m / self.density_voxel_m
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-9:  # the density voxels must nest in the index voxels
            raise ConfigError(
                f"memory.density_voxel_m ({self.density_voxel_m}) must divide index_voxel_m ({self.index_voxel_m}) "
                "a whole number of times, e.g. 0.25 or 0.125"
            )
        if self.initial_capacity < 1:
            raise ConfigError(f"memory.initial_capacity must be >= 1, got {self.initial_capacity}")

    def fingerprint(self) -> dict:
        """The fields that change what the memory holds (saved in .d3m files).

        Capacity hints and the runtime bounds (`RUNTIME_BOUNDS`) are excluded: a map explored without bounds loads
        into a bounded run (which evicts its oldest points on load) and the reverse.
        """
        d = asdict(self)
        for key in ("initial_capacity", "index_voxel_m", *RUNTIME_BOUNDS):
            d.pop(key)
        return d


# never part of a map's fingerprint: max_points applies on load, the others from the next update on
RUNTIME_BOUNDS = ("max_points", "max_points_per_encoding", "max_points_per_voxel", "density_voxel_m")
