"""Heading from a measured rate (the base's own angular rate, or a gyro), integrated on the host's receive clock.

Wheel differencing over-estimates rotation on a skid-steer base (the wheels slip sideways through a turn) and depends
on a track width that is rarely known well, so turns close on a measured rate where the base has one. Integration is
trapezoidal; an interval longer than `max_gap_s` (lost frames, a freeze) is not integrated, since nothing is known
about it, and the freeze detector latches the motion in that case anyway.
"""

from __future__ import annotations

import math


class RateIntegrator:
    """Accumulated yaw (rad, unwrapped) from rate samples (rad/s) stamped on one monotonic clock."""

    def __init__(self, max_gap_s: float) -> None:
        self.max_gap_s = max_gap_s
        self.yaw_rad = 0.0
        self.rate_radps = 0.0
        self.stamp_s = -math.inf
        self.samples = 0
        self.gaps = 0

    def add(self, stamp_s: float, rate_radps: float) -> None:
        if not math.isfinite(rate_radps):
            return
        dt = stamp_s - self.stamp_s
        if 0.0 < dt <= self.max_gap_s:
            self.yaw_rad += 0.5 * (self.rate_radps + rate_radps) * dt
        elif self.samples:
            self.gaps += 1
        self.rate_radps = rate_radps
        self.stamp_s = stamp_s
        self.samples += 1
