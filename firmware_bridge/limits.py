"""Per-base limits and timing: what the safety layer enforces before anything reaches the wire."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from firmware_bridge.errors import BridgeConfigError


@dataclass(frozen=True)
class BaseLimits:
    """Limits (SI units) and timing for one base. Validated on construction; messages say which field to change."""

    name: str
    max_linear_mps: float
    max_angular_radps: float
    max_linear_accel_mps2: float
    max_angular_accel_radps2: float
    max_distance_m: float = 2.0  # per forward() command
    max_angle_rad: float = math.pi  # per turn() command
    track_m: float = 0.5  # wheel separation used for odometry yaw (AgileX) and the sims
    distance_tol_m: float = 0.005
    angle_tol_rad: float = math.radians(1.0)
    min_linear_mps: float = 0.02  # creep speed near the goal so the motion never stalls short of it
    min_angular_radps: float = 0.05
    command_timeout_s: float = 0.5  # host deadman: intent must be renewed within this
    feedback_stale_s: float = 0.2  # abort when the newest feedback is older than this
    control_period_s: float = 0.02  # the control loop, and the AgileX 0x111 period
    timeout_factor: float = 3.0  # motion timeout = factor x nominal duration + timeout_margin_s
    timeout_margin_s: float = 0.5
    stall_window_s: float = 0.6  # commanded motion with no progress over this window aborts as stalled
    ready_timeout_s: float = 1.0  # how long to wait for the base to report command mode
    error_mask: int = 0xFFFF  # which base error-code bits abort a motion

    def __post_init__(self) -> None:
        positive = (
            "max_linear_mps", "max_angular_radps", "max_linear_accel_mps2", "max_angular_accel_radps2",
            "max_distance_m", "max_angle_rad", "track_m", "distance_tol_m", "angle_tol_rad", "command_timeout_s",
            "feedback_stale_s", "control_period_s", "timeout_factor", "stall_window_s", "ready_timeout_s",
        )  # fmt: skip
        for key in positive:
            value = getattr(self, key)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise BridgeConfigError(f"base limits {self.name!r}: {key} must be a finite number > 0, got {value!r}")
        if self.min_linear_mps >= self.max_linear_mps:
            raise BridgeConfigError(f"base limits {self.name!r}: min_linear_mps must be below max_linear_mps")
        if self.min_angular_radps >= self.max_angular_radps:
            raise BridgeConfigError(f"base limits {self.name!r}: min_angular_radps must be below max_angular_radps")
        if self.feedback_stale_s <= 2 * self.control_period_s:
            raise BridgeConfigError(
                f"base limits {self.name!r}: feedback_stale_s ({self.feedback_stale_s}) must exceed two control "
                f"periods ({2 * self.control_period_s}); raise it or shorten control_period_s"
            )

    def with_(self, **changes: float) -> BaseLimits:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


BASE_LIMITS: dict[str, BaseLimits] = {
    # AgileX Scout Mini: 0.58 m track; speeds kept well below the base's maxima for indoor navigation.
    "scout_mini": BaseLimits("scout_mini", 0.8, 1.5, 0.8, 2.0, track_m=0.58),
    "scout2": BaseLimits("scout2", 1.0, 1.5, 0.8, 2.0, track_m=0.582),
    "tracer": BaseLimits("tracer", 0.8, 1.5, 0.8, 2.0, track_m=0.555),
    # Kobuki: 0.7 m/s and 180 deg/s are the robot's own maxima; 0.230 m wheelbase from the protocol appendix.
    "kobuki": BaseLimits("kobuki", 0.5, 2.0, 0.8, 3.0, track_m=0.230),
    # Short test motions: forward 0.5 m or turn 45 deg take about 1-2 s.
    "test": BaseLimits("test", 0.5, 1.5, 1.0, 3.0, track_m=0.5),
}


def get_base_limits(name: str | BaseLimits) -> BaseLimits:
    """Named limits (or the limits themselves when given a `BaseLimits`)."""
    if isinstance(name, BaseLimits):
        return name
    try:
        return BASE_LIMITS[name]
    except KeyError:
        raise BridgeConfigError(f"unknown base limits {name!r}; choose one of {sorted(BASE_LIMITS)}") from None
