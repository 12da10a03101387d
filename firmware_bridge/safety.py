"""The one safety layer every backend goes through: command limits, velocity clamps, the latch, the deadman and the
feedback checks (staleness, e-stop, RC override, bumper, hazards, base error codes)."""

from __future__ import annotations

import logging
import math
import threading

from firmware_bridge.errors import BridgeConfigError
from firmware_bridge.limits import BaseLimits
from firmware_bridge.types import Feedback, Reason

log = logging.getLogger(__name__)


class SafetyLayer:
    """Limits and latched stop for one base. Thread-safe: the caller's thread and the control loop both use it."""

    def __init__(self, limits: BaseLimits) -> None:
        self.limits = limits
        self._lock = threading.RLock()  # re-entrant: stop() may run in a signal handler of a thread holding it
        self._latched: str | None = None
        self._latch_detail = ""
        self.clip_count = 0
        self.clamp_count = 0
        self.last_clamp = ""

    # --- limits -------------------------------------------------------------------------------------------------
    def clip_request(self, kind: str, amount: float) -> tuple[float, bool]:
        """Clip a forward distance (m) or turn angle (rad) to the per-command limit; return (commanded, clipped)."""
        if not isinstance(amount, (int, float)) or not math.isfinite(amount):
            raise BridgeConfigError(f"{kind}: amount must be a finite number, got {amount!r}")
        limit = self.limits.max_distance_m if kind == "forward" else self.limits.max_angle_rad
        if abs(amount) <= limit:
            return float(amount), False
        clipped = math.copysign(limit, amount)
        with self._lock:
            self.clip_count += 1
        log.warning("%s %.4f clipped to %.4f (limits %s limit)", kind, amount, clipped, self.limits.name)
        return clipped, True

    def check_velocity(self, linear_mps: float, angular_radps: float) -> tuple[float, float]:
        """A `drive()` request: non-finite values are refused (never silently zeroed); returns the clamped command."""
        for name, value in (("linear_mps", linear_mps), ("angular_radps", angular_radps)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise BridgeConfigError(f"drive(): {name} must be a finite number, got {value!r}")
        return self.clamp_velocity(float(linear_mps), float(angular_radps))

    def clamp_velocity(self, linear_mps: float, angular_radps: float) -> tuple[float, float]:
        """The last line before the wire: clamp to the limits's speed limits; non-finite values become zero.
        Every clamp is counted and kept for `status()`; the log is rate-limited (1st, 10th, 100th, ...)."""
        v = linear_mps if math.isfinite(linear_mps) else 0.0
        w = angular_radps if math.isfinite(angular_radps) else 0.0
        vc = max(-self.limits.max_linear_mps, min(self.limits.max_linear_mps, v))
        wc = max(-self.limits.max_angular_radps, min(self.limits.max_angular_radps, w))
        if vc != linear_mps or wc != angular_radps:
            with self._lock:
                self.clamp_count += 1
                self.last_clamp = f"({linear_mps:.3f}, {angular_radps:.3f}) -> ({vc:.3f}, {wc:.3f})"
                n = self.clamp_count
            if n in (1, 10, 100, 1000) or n % 10000 == 0:
                log.warning("velocity clamped to the %s limits: %s (%d clamps)", self.limits.name, self.last_clamp, n)
        return vc, wc

    # --- latched stop -------------------------------------------------------------------------------------------
    @property
    def latched(self) -> str | None:
        return self._latched

    @property
    def latch_detail(self) -> str:
        return self._latch_detail

    def latch(self, reason: str, detail: str = "") -> None:
        """Latch a stop; the first reason stays until `release()` (never auto-resume)."""
        with self._lock:
            if self._latched is None:
                self._latched = reason
                self._latch_detail = detail
                level = logging.INFO if reason == "stopped" else logging.WARNING
                log.log(level, "motion latched: %s %s", reason, detail)

    def release(self) -> None:
        """Clear the latch (only `MotionBase.reset()` calls this, after checking the cause is gone)."""
        with self._lock:
            self._latched = None
            self._latch_detail = ""

    # --- feedback checks ----------------------------------------------------------------------------------------
    def check_feedback(self, fb: Feedback | None, now_s: float) -> tuple[str, str] | None:
        """The reason to abort now, with a detail string, or None when the feedback allows motion."""
        if fb is None:
            return Reason.FEEDBACK_STALE, "no feedback received yet"
        age = now_s - fb.stamp_s
        if age > self.limits.feedback_stale_s:
            return Reason.FEEDBACK_STALE, f"newest feedback is {age * 1000:.0f} ms old"
        if fb.estop:
            return Reason.ESTOP, "the base reports an e-stop"
        if fb.rc_override:
            return Reason.RC_OVERRIDE, f"the base left command mode (mode {fb.mode})"
        if fb.bumper:
            return Reason.BUMPER, "bumper pressed"
        if fb.hazard:
            return Reason.HAZARD, "cliff or wheel drop"
        if fb.error_code & self.limits.error_mask:
            return Reason.BASE_ERROR, f"base error code 0x{fb.error_code:04x}"
        return None
