"""`SafetyConfig`: the one configuration of the gate, the collision monitor and the mount check (robot file
`[safety]`). The shipped values are the ones tests and benchmarks run with; there is no test-only threshold.
"""

from __future__ import annotations

from dataclasses import dataclass

from runtime.errors import ConfigError


def _number(name: str, value: object, lo: float, hi: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not lo <= value <= hi:
        raise ConfigError(f"[safety] {name} must be a number in [{lo}, {hi}], got {value!r}")


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds in metres and seconds; distances ahead are measured from the bumper (see `Footprint`)."""

    stop_distance_m: float = 0.25  # the gate leaves at least this much between bumper and obstacle
    side_margin_m: float = 0.05  # the corridor and the turn's footprint are grown by this on each side
    floor_clearance_m: float = 0.05  # points lower than this are floor
    min_depth_points: int = 20  # fewer depth hits than this in a region is noise
    min_memory_points: int = 3  # memory points are patch centres, far sparser than depth pixels
    min_lidar_points: int = 3  # a 2D lidar at 1 degree shows a 5 cm table leg 1 m away as about 3 echoes
    pixel_stride: int = 2  # deproject every n-th pixel in each direction
    # collision monitor (while the base moves)
    stop_zone_m: float = 0.0  # 0: from the limits, reaction_s * v_max + monitor_margin_m (see collision_monitor.py)
    slow_zone_m: float = 0.0  # 0: twice the stop zone
    reaction_s: float = 0.3  # frame period + processing + one control period, the time a stop takes to reach the wire
    monitor_margin_m: float = 0.1
    slow_ratio: float = 0.5  # in the slow zone the forward speed is capped at this fraction of the top speed
    slow_clear_s: float = 0.3  # the cap is lifted once no source has seen the slow zone occupied for this long
    camera_silence_s: float = 0.3  # no frame for longer than this while moving: stop
    # camera mount check (at start)
    max_blind_zone_m: float = 2.0  # bumper to the nearest visible floor point, ahead
    accept_blind_zone: bool = False  # the operator accepts a larger blind zone (written in the robot file)
    # without a lidar, a turn whose sweep reaches floor no frame has shown is shortened or refused
    # (runtime/safety/observed.py) unless the operator keeps the space around the body clear and says so here
    accept_unobserved_turns: bool = False

    def __post_init__(self) -> None:
        _number("stop_distance_m", self.stop_distance_m, 0.01, 2.0)
        _number("side_margin_m", self.side_margin_m, 0.0, 1.0)
        _number("floor_clearance_m", self.floor_clearance_m, 0.0, 0.5)
        for name in ("min_depth_points", "min_memory_points", "min_lidar_points", "pixel_stride"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 10000:
                raise ConfigError(f"[safety] {name} must be a whole number in [1, 10000], got {value!r}")
        _number("stop_zone_m", self.stop_zone_m, 0.0, 5.0)
        _number("slow_zone_m", self.slow_zone_m, 0.0, 10.0)
        _number("reaction_s", self.reaction_s, 0.0, 2.0)
        _number("monitor_margin_m", self.monitor_margin_m, 0.0, 2.0)
        _number("slow_ratio", self.slow_ratio, 0.05, 1.0)
        _number("slow_clear_s", self.slow_clear_s, 0.0, 5.0)
        _number("camera_silence_s", self.camera_silence_s, 0.05, 5.0)
        _number("max_blind_zone_m", self.max_blind_zone_m, 0.0, 20.0)
        if not isinstance(self.accept_unobserved_turns, bool):
            raise ConfigError(f"[safety] accept_unobserved_turns must be true or false, got "
                              f"{self.accept_unobserved_turns!r}")
        if not isinstance(self.accept_blind_zone, bool):
            raise ConfigError(f"[safety] accept_blind_zone must be true or false, got {self.accept_blind_zone!r}")
        if self.slow_zone_m and self.stop_zone_m and self.slow_zone_m < self.stop_zone_m:
            raise ConfigError("[safety] slow_zone_m must be >= stop_zone_m (or 0 for twice the stop zone)")

    def zones_m(self, max_linear_mps: float) -> tuple[float, float]:
        """(stop, slow) zone lengths ahead of the bumper for a base whose top speed is `max_linear_mps`."""
        stop = self.stop_zone_m or self.reaction_s * max_linear_mps + self.monitor_margin_m
        slow = self.slow_zone_m or 2 * stop
        return stop, max(slow, stop)
