"""AgileX V2 feedback state: decoded 0x211 / 0x221 / 0x311 frames (and optional gyro samples) checked for plausibility
and turned into one `Feedback`, under one lock (the receive thread writes, the control loop reads).

Heading (`BaseLimits.heading_source`): `base_rate` integrates the base's own 0x221 angular rate, `gyro` integrates
samples given to `feed_gyro` (e.g. the D435i's gyro turned into the base's z axis), `wheels` differences the 0x311
wheel travel over `track_m` (the documented fallback; it over-estimates skid-steer turns). All three are kept, so a
test or the status can compare them; only the selected one closes the turns.

Plausibility: a 0x211 whose rolling counter did not advance is stale (it does not refresh the feedback stamp); a 0x311
whose wheel travel jumped further than the base can move since the previous one is rejected and counted, and the next
frame is measured from it (an odometry reset on the base costs one frame, not a jump).
"""

from __future__ import annotations

import math
import threading

from firmware_bridge.agilex import codec
from firmware_bridge.heading import RateIntegrator
from firmware_bridge.limits import BaseLimits
from firmware_bridge.types import Feedback, LinkHealth

PHYSICAL_MAX_WHEEL_MPS = 3.0  # no wheel of these bases moves faster (limits above this are refused as absurd)


class AgilexState:
    """Decoded feedback and its derived odometry; every method takes the lock."""

    def __init__(self, limits: BaseLimits, health: LinkHealth) -> None:
        self.lock = threading.Lock()
        self.limits = limits
        self.health = health
        self.sys_stamp = -math.inf
        self.motion_stamp = -math.inf
        self.odom_stamp = -math.inf
        self.count: int | None = None
        self.vehicle_state = 0
        self.control_mode = codec.MODE_STANDBY
        self.battery_v = math.nan
        self.error_code = 0
        self.linear = 0.0
        self.wheels: tuple[float, float] | None = None
        self.distance = 0.0
        self.x = 0.0
        self.y = 0.0
        self.yaw_wheels = 0.0
        self.rate = RateIntegrator(limits.feedback_stale_s)
        self.gyro = RateIntegrator(limits.feedback_stale_s)
        self.seen_can_mode = False  # since the last enable: leaving CAN mode after this is an RC override

    def on_system(self, values: dict, now: float) -> None:
        count = int(values["count"])
        with self.lock:
            stuck = self.count is not None and count == self.count
            self.count = count
            self.vehicle_state = int(values["vehicle_state"])
            self.control_mode = int(values["control_mode"])
            self.battery_v = float(values["battery_voltage"])
            self.error_code = int(values["error_code"])
            if self.control_mode == codec.MODE_CAN:
                self.seen_can_mode = True
            if stuck:
                self.health.counter_errors += 1  # the base's state machine is not running: stale, not fresh
            else:
                self.sys_stamp = now

    def on_motion(self, values: dict, now: float) -> None:
        with self.lock:
            self.linear = float(values["linear_velocity"])
            self.rate.add(now, float(values["angular_velocity"]))
            self.motion_stamp = now

    def on_gyro(self, stamp_s: float, rate_radps: float) -> None:
        with self.lock:
            self.gyro.add(stamp_s, rate_radps)

    def on_odometry(self, values: dict, now: float) -> bool:
        """Integrate one 0x311; False when it was rejected as implausible."""
        left, right = float(values["left_wheel"]), float(values["right_wheel"])
        with self.lock:
            if self.wheels is not None:
                dl, dr = left - self.wheels[0], right - self.wheels[1]
                gap = min(max(now - self.odom_stamp, self.limits.control_period_s), 1.0)
                bound = PHYSICAL_MAX_WHEEL_MPS * gap + self.limits.max_odom_jump_m
                if max(abs(dl), abs(dr)) > bound:
                    self.wheels = (left, right)
                    self.health.implausible += 1
                    return False
                d = 0.5 * (dl + dr)
                self.yaw_wheels += (dr - dl) / self.limits.track_m
                yaw = self._yaw()
                self.x += d * math.cos(yaw)
                self.y += d * math.sin(yaw)
                self.distance += d
            self.wheels = (left, right)
            self.odom_stamp = now
            return True

    def _yaw(self) -> float:
        source = self.limits.heading_source
        if source == "base_rate":
            return self.rate.yaw_rad
        if source == "gyro":
            return self.gyro.yaw_rad
        return self.yaw_wheels

    def feedback(self) -> Feedback | None:
        with self.lock:
            if self.wheels is None or self.sys_stamp == -math.inf:
                return None
            source = self.limits.heading_source
            stamps = [self.sys_stamp, self.odom_stamp, self.motion_stamp]
            if source == "gyro":
                stamps.append(self.gyro.stamp_s)
            rate = self.gyro.rate_radps if source == "gyro" else self.rate.rate_radps
            mode = self.control_mode
            return Feedback(
                stamp_s=min(stamps),
                distance_m=self.distance,
                yaw_rad=self._yaw(),
                x_m=self.x,
                y_m=self.y,
                linear_mps=self.linear,
                angular_radps=rate,
                mode=codec.MODE_NAMES.get(mode, f"0x{mode:02x}"),
                estop=self.vehicle_state == codec.VEHICLE_ESTOP,
                rc_override=self.seen_can_mode and mode != codec.MODE_CAN,
                battery_v=self.battery_v,
                error_code=self.error_code | (0x8000 if self.vehicle_state == codec.VEHICLE_EXCEPTION else 0),
                ready=mode == codec.MODE_CAN,
                heading_source=source,
            )

    def headings(self) -> dict[str, float]:
        """Every heading estimate (rad), for status and tests."""
        with self.lock:
            return {"base_rate": self.rate.yaw_rad, "gyro": self.gyro.yaw_rad, "wheels": self.yaw_wheels}
