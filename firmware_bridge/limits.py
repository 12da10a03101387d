"""Per-base limits and timing: what the safety layer enforces before anything reaches the wire.

Every preset says where its numbers come from (`track_source`). Values are validated when built, also when a robot
file overrides them: non-finite, out of range or physically absurd for these bases is a `BridgeConfigError` naming the
key. Backends check in addition that the speeds fit their wire encoding (AgileX: the DBC's 0x111 signal ranges).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from firmware_bridge.errors import BridgeConfigError

HEADING_SOURCES = ("base_rate", "gyro", "wheels")
_TEXT = ("name", "track_source", "heading_source")
_ZERO_OK = ("min_linear_mps", "min_angular_radps", "timeout_margin_s", "error_mask")
_ABSURD = " (physically absurd for these indoor bases)"
_RANGES = {  # (exclusive low, inclusive high)
    "max_linear_mps": (0.0, 3.0), "max_angular_radps": (0.0, 2 * math.pi),
    "max_linear_accel_mps2": (0.0, 10.0), "max_angular_accel_radps2": (0.0, 20.0),
    "max_distance_m": (0.0, 10.0), "max_angle_rad": (0.0, 2 * math.pi), "track_m": (0.05, 2.0),
    "min_linear_mps": (0.0, 3.0), "min_angular_radps": (0.0, 2 * math.pi), "distance_tol_m": (0.0, 0.5),
    "angle_tol_rad": (0.0, 0.5), "command_timeout_s": (0.0, 5.0), "feedback_stale_s": (0.0, 2.0),
    "control_period_s": (0.0, 0.2), "timeout_factor": (1.0, 20.0), "timeout_margin_s": (0.0, 10.0),
    "stall_window_s": (0.0, 10.0), "ready_timeout_s": (0.0, 10.0), "error_mask": (0, 0xFFFF),
    "max_odom_jump_m": (0.0, 1.0),
}  # fmt: skip
_WHY = {k: _ABSURD for k in ("max_linear_mps", "max_angular_radps", "max_linear_accel_mps2",
                             "max_angular_accel_radps2", "track_m")}  # fmt: skip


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
    track_m: float = 0.5  # wheel separation; only the `wheels` heading fallback uses it
    track_source: str = "not a real base: the simulated firmware's default"  # where track_m comes from
    heading_source: str = "base_rate"  # base_rate: the base's own rate/gyro | gyro: fed by feed_gyro() | wheels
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
    max_odom_jump_m: float = 0.05  # feedback whose wheel travel jumps more than this beyond max speed x gap is rejected

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in _TEXT:
                if not isinstance(value, str):
                    raise BridgeConfigError(f"base limits {self.name!r}: {f.name} must be text, got {value!r}; "
                                            f"write it in quotes")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise BridgeConfigError(f"base limits {self.name!r}: {f.name} must be a finite number, got {value!r}; "
                                        f"change {f.name}")
            low, high = _RANGES.get(f.name, (0.0, math.inf))
            if not (low < value <= high) and not (f.name in _ZERO_OK and value == 0):
                raise BridgeConfigError(
                    f"base limits {self.name!r}: {f.name} = {value!r} is outside ({low}, {high}]"
                    f"{_WHY.get(f.name, '')}; change {f.name}"
                )
        if self.heading_source not in HEADING_SOURCES:
            raise BridgeConfigError(f"base limits {self.name!r}: heading_source must be one of {HEADING_SOURCES}, "
                                    f"got {self.heading_source!r}; set heading_source to one of them")  # fmt: skip
        if self.min_linear_mps >= self.max_linear_mps:
            raise BridgeConfigError(f"base limits {self.name!r}: min_linear_mps must be below max_linear_mps; lower "
                                    f"min_linear_mps")
        if self.min_angular_radps >= self.max_angular_radps:
            raise BridgeConfigError(f"base limits {self.name!r}: min_angular_radps must be below max_angular_radps; "
                                    f"lower min_angular_radps")
        if self.feedback_stale_s <= 2 * self.control_period_s:
            raise BridgeConfigError(
                f"base limits {self.name!r}: feedback_stale_s ({self.feedback_stale_s}) must exceed two control "
                f"periods ({2 * self.control_period_s}); raise it or shorten control_period_s"
            )

    def with_(self, **changes: float | str) -> BaseLimits:
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)


_UNCITED = ("unverified: carried over from an earlier version of this file, not from a manual; measure the "
            "wheel separation (docs/bridge-safety.md) before using heading_source = 'wheels'")  # fmt: skip

BASE_LIMITS: dict[str, BaseLimits] = {
    # AgileX: speeds kept well below the bases' maxima for indoor navigation; heading from the base's 0x221 rate.
    "scout_mini": BaseLimits("scout_mini", 0.8, 1.5, 0.8, 2.0, track_m=0.58, track_source=_UNCITED),
    "scout2": BaseLimits("scout2", 1.0, 1.5, 0.8, 2.0, track_m=0.582, track_source=_UNCITED),
    "tracer": BaseLimits("tracer", 0.8, 1.5, 0.8, 2.0, track_m=0.555, track_source=_UNCITED),
    # Kobuki: 0.7 m/s and 180 deg/s are the robot's own maxima; heading from its factory-calibrated gyro.
    "kobuki": BaseLimits("kobuki", 0.5, 2.0, 0.8, 3.0, track_m=0.230,
                         track_source="kobuki_core protocol appendix: 230 mm between the wheel centres"),
    # Short test motions: forward 0.5 m or turn 45 deg take about 1-2 s.
    "test": BaseLimits("test", 0.5, 1.5, 1.0, 3.0, track_m=0.5),
}

GENTLE = {"max_linear_mps": 0.2, "max_angular_radps": 0.5, "max_linear_accel_mps2": 0.4,
          "max_angular_accel_radps2": 1.0, "max_distance_m": 1.0, "max_angle_rad": math.pi / 2}  # fmt: skip


def gentle(limits: BaseLimits) -> BaseLimits:
    """Bring-up limits: the given limits with speeds, accelerations and per-command amounts capped (`dynam3d base`
    uses them unless told `--full-speed`), so a first motion on a new robot is slow and short."""
    capped = {k: min(getattr(limits, k), v) for k, v in GENTLE.items()}
    capped["min_linear_mps"] = min(limits.min_linear_mps, 0.5 * capped["max_linear_mps"])
    capped["min_angular_radps"] = min(limits.min_angular_radps, 0.5 * capped["max_angular_radps"])
    return replace(limits, name=f"{limits.name}+gentle", **capped)


def get_base_limits(name: str | BaseLimits) -> BaseLimits:
    """Named limits (or the limits themselves when given a `BaseLimits`)."""
    if isinstance(name, BaseLimits):
        return name
    try:
        return BASE_LIMITS[name]
    except KeyError:
        raise BridgeConfigError(f"unknown base limits {name!r}; choose one of {sorted(BASE_LIMITS)}") from None
