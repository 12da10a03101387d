"""Compat profiles: named sets of explicit flags that decide which model inputs the runtime produces.

A model is only correct with the inputs it was trained on (dynam3d-reference.md §11). `reference` reproduces what the
public training code feeds its models; `paper` is the method as the paper describes it. Memory-corrupting bookkeeping
bugs of the public code (patch id != row, zone id reuse; reference §4.4, §5) are reproduced by neither.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields

from runtime.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CompatProfile:
    """Every behaviour the two profiles disagree on, one flag each (README's profile table lists them with sources)."""

    name: str
    depth24_from_first_row: bool  # §11 row 1: 24x24 depth grid built from image row 0 (POL:339)
    clip_ln_post: bool  # §11 row 6: memory CLIP features with ln_post before proj (VLN) or without (pre-training)
    fastsam_bgr: bool  # §11 row 9: FastSAM sees the channel-swapped image (numpy treated as BGR)
    drop_camera_height: bool  # §11 row 11: world z relative to the camera, camera height dropped
    snap_zone_centres: bool  # §11 row 4: an updated existing zone's centre is the mean of cell centres
    reencode_on_partial_cull: bool  # §11 row 12: re-encode and re-centre an instance that lost some points
    norm_of_world_position: bool  # §11 row 3: 4th/7th encoder input is ||p_world|| (kept in both: weights need it)
    num_merge_proposals: int = 2  # §11 row 8: K nearest instances asked to the discriminator
    merge_max_distance_m: float | None = None  # §11 row 8 has no distance gate; paper: farther proposals never merge
    # culling at the edges (reference §3, §1.2 step 4); the paper profile keeps the project's choices
    cull_trunc_pixels: bool = False  # §3.3: u = trunc(fx x/z + cx) (toward zero, (-1,0) -> 0); else nearest pixel
    cull_far_inclusive: bool = False  # §3.4: 0 < z_c <= far; else z_c < far
    cull_fill_holes: bool = False  # §1.2 step 4: zero depth -> its column's max, culled against; else never culled
    # background segments (floor, walls, ceiling): "keep" as instances (public code) or "drop" from the instance layer
    background: str = "keep"

    def fingerprint(self) -> dict:
        """Flags as a plain dict, stored in saved memories and build manifests so mismatches are refused."""
        return asdict(self)


COMPAT_PROFILES: dict[str, CompatProfile] = {
    "reference": CompatProfile(
        name="reference",
        depth24_from_first_row=True,
        clip_ln_post=True,
        fastsam_bgr=True,
        drop_camera_height=True,
        snap_zone_centres=True,
        reencode_on_partial_cull=False,
        norm_of_world_position=True,
        cull_trunc_pixels=True,
        cull_far_inclusive=True,
        cull_fill_holes=True,
        background="keep",
    ),
    "paper": CompatProfile(
        name="paper",
        depth24_from_first_row=False,
        clip_ln_post=True,
        fastsam_bgr=False,
        drop_camera_height=False,
        snap_zone_centres=False,
        reencode_on_partial_cull=True,
        norm_of_world_position=True,
        merge_max_distance_m=1.0,
        background="drop",
    ),
}


def get_compat(name: str) -> CompatProfile:
    """Look a profile up by name, with an error that lists the valid names."""
    try:
        return COMPAT_PROFILES[name]
    except KeyError:
        raise ConfigError(f"unknown compat profile {name!r}; choose one of {sorted(COMPAT_PROFILES)}") from None


COMPAT_FLAGS = [f.name for f in fields(CompatProfile) if f.name != "name"]


REFERENCE_WARNING = (
    "compat profile 'reference': patch depth comes from the first image row (reference §1.2 step 2) and culling of "
    "moved objects is weak, as in the public code; use a build without VLN weights or --compat paper for a memory "
    "that follows a changing scene"
)
_warned: set[str] = set()


def announce_compat(profile: CompatProfile, origin: str, out: Callable[[str], None] = print) -> str:
    """Print which compat profile a command uses and why (`origin`, e.g. "the build's default"); in `reference`
    mode log `REFERENCE_WARNING` once per process. Returns the printed line."""
    line = f"compat profile: {profile.name} ({origin})"
    out(line)
    if profile.depth24_from_first_row and profile.name not in _warned:
        _warned.add(profile.name)
        log.warning(REFERENCE_WARNING)
    return line


def compat_origin(chosen: str | None, build_weights: str) -> str:
    """Words for `announce_compat`: given on the command line, or the build's default from its weights."""
    return "--compat" if chosen else f"the build's default for {build_weights} weights"
