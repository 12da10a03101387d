"""`SegmenterConfig`: the thresholds of the weight-free segmenter (runtime/perception/segmenter.py), validated so a
bad value is refused with the range it must be in."""

from __future__ import annotations

from dataclasses import dataclass

from runtime.errors import ConfigError


@dataclass(frozen=True)
class SegmenterConfig:
    """Thresholds of the weight-free segmenter.

    Defaults tuned on the tuning seeds of both sim families only (`sim.scenarios.TUNING_SEEDS`,
    `sim.looks.LOOKS_TUNING_SEEDS`); bench/perception.py reports them on the held-out seeds of each.
    """

    work_width: int = 320  # working resolution (px); height follows the aspect ratio
    depth_abs_m: float = 0.03  # a depth step larger than depth_abs_m + depth_rel * depth is a cut
    depth_rel: float = 0.04
    normal_deg: float = 45.0  # normals turning by more than this between neighbours is a cut (0 disables)
    color_delta: float = 9.0  # CIELAB distance (OpenCV 8-bit Lab units) between neighbours that is a cut
    min_area_frac: float = 0.002  # regions smaller than this share of the image join their nearest neighbour
    texture_blobs: bool = True  # a solid patch of regions too small to keep becomes one region (a far checker)
    merge: bool = True  # join faces of one object (convex edge, no depth step, similar chroma)
    merge_chroma: float = 18.0  # max distance of mean CIELAB (a, b) between regions that may join
    merge_lab: bool = True  # lightness counts too: regions join only if their lightness ratio >= lightness_ratio_min
    lightness_ratio_min: float = 0.55  # (L + 8) ratio two faces of one object under the sim's light stay above
    pattern_min: int = 2  # unlike neighbours join when each has this many neighbours like the other (0 disables)
    enclosed_frac: float = 0.6  # a region behind one framing this share of its boundary joins it (0 disables)
    part_max_frac: float = 0.06  # regions both below this share of the image may join as parts of one object:
    convex_any_colour: bool = True  # at a convex crease whatever their colours (a two-tone robot's body and lid),
    # and at a concave crease when their colours match (a lid and the head on it); 0 disables both
    convex_min: float = 0.02  # (n1 - n2) . (c1 - c2) / |c1 - c2| above this is a convex edge
    max_jump_frac: float = 0.3  # regions whose shared boundary is more than this share depth steps stay apart
    min_edge_px: int = 4  # shared boundary (working px) needed before two regions may join

    def __post_init__(self) -> None:
        if not 16 <= self.work_width <= 4096:
            raise ConfigError(f"segmenter work_width={self.work_width} must be in [16, 4096] px (320 for VGA)")
        if self.depth_abs_m < 0 or self.depth_rel < 0:
            raise ConfigError("segmenter depth_abs_m and depth_rel must be >= 0 (e.g. 0.03 m and 0.04)")
        if not 0 <= self.normal_deg <= 180:
            raise ConfigError(f"segmenter normal_deg={self.normal_deg} must be in [0, 180] (0 disables normals)")
        if self.color_delta <= 0:
            raise ConfigError(f"segmenter color_delta={self.color_delta} must be > 0 (e.g. 9)")
        if not 0 < self.lightness_ratio_min <= 1:
            raise ConfigError(f"segmenter lightness_ratio_min={self.lightness_ratio_min} must be in (0, 1] (e.g. 0.55)")
        if self.pattern_min < 0:
            raise ConfigError(f"segmenter pattern_min={self.pattern_min} must be >= 0 (2; 0 disables pattern joins)")
        if not 0 <= self.enclosed_frac <= 1:
            raise ConfigError(f"segmenter enclosed_frac={self.enclosed_frac} must be in [0, 1] (0.6; 0 disables)")
        if not 0 <= self.part_max_frac <= 1:
            raise ConfigError(f"segmenter part_max_frac={self.part_max_frac} must be in [0, 1] (0.06; 0 disables)")
        if not 0 <= self.min_area_frac < 0.5:
            raise ConfigError(f"segmenter min_area_frac={self.min_area_frac} must be in [0, 0.5) (e.g. 0.002)")
