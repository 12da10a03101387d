"""`MotionBase`: the motion interface every backend implements, with the shared guarded control loop.

The loop (`firmware_bridge.control`) runs in its own thread at the limits's control period. It executes discrete
motions closed-loop on the backend's feedback, reads the latch and applies the safety layer on every tick, and sends
the velocity command itself (never a kernel periodic task), so a hung or killed host lets the base's own command
timeout fire. Backends only move bytes: `_open`, `_close`, `_enable`, `_clear_errors`, `_write_velocity`, `_feedback`.

Signal handlers call `request_stop()`, which only bumps a counter that the control loop acts on; `stop()` also sends
zero itself when the wire is free. After either, no non-zero command reaches the wire until `reset()`.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from abc import ABC, abstractmethod

from firmware_bridge.control import ZERO_TICKS_AFTER_STOP, ControlLoop, Job
from firmware_bridge.errors import BridgeError, ResetRefused
from firmware_bridge.limits import BaseLimits, get_base_limits
from firmware_bridge.motion import nominal_duration_s
from firmware_bridge.safety import SafetyLayer
from firmware_bridge.types import BaseStatus, Feedback, LinkHealth, MotionResult, Reason

log = logging.getLogger(__name__)


class MotionBase(ControlLoop, ABC):
    """Turn, forward, stop, reset, pose and status of a mobile base; a context manager whose exit stops the base."""

    backend_name = "abstract"

    def __init__(self, limits: str | BaseLimits = "test") -> None:
        self.limits = get_base_limits(limits)
        self.safety = SafetyLayer(self.limits)
        self.health = LinkHealth()
        self._cv = threading.Condition()  # an RLock inside: a signal handler in a thread holding it can re-enter
        self._wire_lock = threading.Lock()
        self._job: Job | None = None
        self._velocity: tuple[float, float] | None = None
        self._intent_s = time.monotonic()
        self._zero_ticks = 0
        self._latch_seen = False
        self._stop_counter = itertools.count(1)  # next() is atomic: safe from a signal handler and any thread
        self._stops = 0  # the newest stop request
        self._stops_handled = 0  # the newest one the control loop has latched
        self._last_arrival_s: float | None = None
        self._arrival_gap_s = 0.0
        self._running = False
        self._thread: threading.Thread | None = None
        self.deadman_trips = 0
        self.freezes = 0
        self.internal_faults = 0
        self.last_command: tuple[float, float] | None = None
        self._speed_cap_mps: float | None = None  # the forward speed bound of set_speed_cap (None: the limits')
        self.capped_ticks = 0

    # --- backend hooks ------------------------------------------------------------------------------------------
    @abstractmethod
    def _open(self) -> None:
        """Open the link (bus, port) and start receiving feedback."""

    @abstractmethod
    def _close(self) -> None:
        """Close the link; must not raise."""

    @abstractmethod
    def _enable(self) -> None:
        """Put the base into command mode (AgileX: 0x421 CAN mode); may be a no-op."""

    @abstractmethod
    def _clear_errors(self) -> None:
        """Ask the base to clear its error codes (AgileX 0x441); may be a no-op."""

    @abstractmethod
    def _write_velocity(self, linear_mps: float, angular_radps: float) -> None:
        """Put one velocity command on the wire; raise LinkError on failure."""

    @abstractmethod
    def _feedback(self) -> Feedback | None:
        """The newest decoded feedback, or None before any arrived."""

    def _link_fault(self) -> str | None:
        """A receive-side link fault (bus-off, port gone) as a message, or None while the link is healthy."""
        return None

    # --- lifecycle ----------------------------------------------------------------------------------------------
    def start(self) -> MotionBase:
        """Open the link, enable command mode and start the control loop. Returns self."""
        if self._running:
            return self
        self._open()
        self._enable()
        self._running = True
        self._thread = threading.Thread(target=self._loop, name=f"{self.backend_name}-control", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + self.limits.ready_timeout_s
        while self._safe_feedback() is None and time.monotonic() < deadline:  # drive() right after start() works
            time.sleep(self.limits.control_period_s / 2)
        return self

    def close(self) -> None:
        """Stop the base, end the control loop and close the link."""
        if self._running:
            try:
                self.stop()
                time.sleep(self.limits.control_period_s * (ZERO_TICKS_AFTER_STOP + 1))
            finally:
                self._running = False
                with self._cv:
                    self._cv.notify_all()
                if self._thread is not None:
                    self._thread.join(timeout=2.0)
        self._close()

    def __enter__(self) -> MotionBase:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- discrete motions ---------------------------------------------------------------------------------------
    def forward(self, distance_m: float) -> MotionResult:
        """Drive straight by `distance_m` (negative: backwards), closed-loop on wheel odometry. Blocks until done."""
        return self._run("forward", distance_m)

    def turn(self, angle_rad: float) -> MotionResult:
        """Rotate in place by `angle_rad` (positive: counter-clockwise, z up), closed-loop on feedback. Blocks."""
        return self._run("turn", angle_rad)

    def _run(self, kind: str, amount: float) -> MotionResult:
        commanded, clipped = self.safety.clip_request(kind, amount)
        if not self._running:
            raise BridgeError(f"{self.backend_name}: the base is not started; use it as a context manager")
        now = time.monotonic()
        job = Job(kind, float(amount), commanded, clipped, now, threading.Event())
        with self._cv:
            if self.safety.latched is not None or self._stops != self._stops_handled:
                latched = self.safety.latched or Reason.STOPPED
                return MotionResult(
                    False, Reason.LATCHED, kind, float(amount), commanded, 0.0, 0.0,
                    clipped=clipped, detail=f"latched by {latched}; call reset()",
                )  # fmt: skip
            self._preempt_locked(now)
            self._velocity = None
            self._job = job
            self._intent_s = now
            self._cv.notify_all()
        # A stop landing anywhere after the check above is seen by the next tick, which reads the latch first.
        # The waiting caller renews intent while it waits, so for discrete motions the host deadman only proves this
        # process's caller thread is alive; freezes, a dead loop and a dead host are caught by the other layers
        # (docs/bridge-safety.md). The wait is bounded and checks that the control thread is alive.
        while not job.done.wait(0.05):
            self.renew()
            alive = self._thread is not None and self._thread.is_alive()
            if not alive or time.monotonic() > job.created_s + self._wait_bound_s(job):
                why = "the control thread died" if not alive else f"no result within {self._wait_bound_s(job):.1f} s"
                self._internal_fault(RuntimeError(why), where="caller's wait")
                break
        assert job.result is not None
        return job.result

    def set_speed_cap(self, linear_mps: float | None) -> float | None:
        """Bound the linear speed of the running motion (and of later ones) from the next control tick on; None lifts
        the bound. The value is clipped into [min_linear_mps, max_linear_mps]; a running forward's timeout grows to
        what the whole distance takes at the cap. Turns are not capped. Stops and the latch are unaffected. Returns
        the cap in force."""
        if linear_mps is not None and (isinstance(linear_mps, bool) or not isinstance(linear_mps, int | float)
                                       or not math.isfinite(linear_mps) or linear_mps < 0):
            raise BridgeError(f"{self.backend_name}: a speed cap must be a number of m/s >= 0 or None, got "
                              f"{linear_mps!r}")
        p = self.limits
        cap = None if linear_mps is None else min(max(float(linear_mps), p.min_linear_mps), p.max_linear_mps)
        with self._cv:
            self._speed_cap_mps = cap
            job = self._job
            if cap is not None and job is not None and job.motion is not None and job.kind == "forward":
                m = job.motion
                at_cap_s = nominal_duration_s(abs(m.target), cap, p.max_linear_accel_mps2)
                need_s = time.monotonic() - m.started_s + p.timeout_factor * at_cap_s + p.timeout_margin_s
                m.timeout_s = max(m.timeout_s, need_s)
        return cap

    @property
    def speed_cap_mps(self) -> float | None:
        return self._speed_cap_mps

    # --- velocity mode ------------------------------------------------------------------------------------------
    def drive(self, linear_mps: float, angular_radps: float) -> tuple[float, float]:
        """Hold a velocity until the next call; it lapses (zero, then silence) unless renewed within
        `command_timeout_s`. Returns the clamped command (clamps are counted in `status()`). Raises BridgeConfigError
        for a non-finite value and BridgeError while a stop is latched."""
        v, w = self.safety.check_velocity(linear_mps, angular_radps)
        with self._cv:
            if self.safety.latched is not None or self._stops != self._stops_handled:
                raise BridgeError(f"{self.backend_name}: latched by {self.safety.latched}; call reset() first")
            now = time.monotonic()
            self._preempt_locked(now)
            self._velocity = (v, w)
            self._intent_s = now
        return v, w

    def renew(self) -> None:
        """Renew the host's intent (the deadman)."""
        self._intent_s = time.monotonic()

    # --- stop / reset -------------------------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Signal-handler safe: only records the request; the control loop latches `stopped` and sends zero on its
        next tick (within one control period), and no non-zero command decided before it reaches the wire."""
        self._stops = next(self._stop_counter)

    def stop(self) -> None:
        """Cancel any motion, send zero now and for a few periods, and latch until `reset()`."""
        self._stops = next(self._stop_counter)
        self.safety.latch(Reason.STOPPED, "stop() called")
        if self._cv.acquire(timeout=0.1):
            try:
                self._preempt_locked(time.monotonic(), Reason.STOPPED, "stop() called")
                self._velocity = None
                self._zero_ticks = ZERO_TICKS_AFTER_STOP
                self._latch_seen = True
            finally:
                self._cv.release()
        if self._running:
            self._send_zero_quietly(lock_timeout_s=2 * self.limits.control_period_s)

    def reset(self) -> None:
        """Clear a latched stop after checking its cause is gone; clear base errors and link faults, re-enable
        command mode. A stop requested while reset() runs wins: the latch stays and ResetRefused is raised."""
        stops0 = self._stops
        if not self._running or self._thread is None or not self._thread.is_alive():
            raise ResetRefused(f"{self.backend_name}: the control loop is not running; close and open the base")
        self._clear_link_fault()
        fb = self._safe_feedback()
        now = time.monotonic()
        if fb is None or now - fb.stamp_s > self.limits.feedback_stale_s:
            raise ResetRefused(f"{self.backend_name}: no fresh feedback from the base; check the link before reset()")
        if fb.estop:
            raise ResetRefused(f"{self.backend_name}: the base's e-stop is engaged; release it, then reset()")
        if fb.bumper or fb.hazard:
            raise ResetRefused(f"{self.backend_name}: bumper, cliff or wheel-drop still active; clear it, then reset()")
        if not self._wire_lock.acquire(timeout=1.0):
            raise ResetRefused(f"{self.backend_name}: the wire is busy; try reset() again")
        try:
            self._clear_errors()
            self._enable()
        finally:
            self._wire_lock.release()
        deadline = now + self.limits.ready_timeout_s
        while time.monotonic() < deadline:
            fb = self._safe_feedback()
            if fb is not None and fb.ready and not fb.rc_override and not fb.error_code & self.limits.error_mask:
                break
            time.sleep(self.limits.control_period_s)
        else:
            raise ResetRefused(
                f"{self.backend_name}: the base did not return to command mode within {self.limits.ready_timeout_s}"
                " s (RC transmitter still in control, or an error code persists); switch the RC transmitter to "
                "command mode or off, read the error code with `dynam3d base status`, then reset again"
            )
        if self._link_fault() is not None:
            raise ResetRefused(f"{self.backend_name}: the link fault persists: {self._link_fault()}; check the "
                               f"cable and the bus (`dynam3d base status`), then reset again")
        with self._cv:
            self._stops_handled = self._stops
            self.safety.release()
            self._latch_seen = False
            self._arrival_gap_s = 0.0
            if self._stops != stops0:  # re-checked after the release: a stop in between is never lost
                self.safety.latch(Reason.STOPPED, "stop requested during reset()")
                raise ResetRefused(f"{self.backend_name}: a stop was requested during reset(); reset() again")
        log.info("%s: latch released by reset()", self.backend_name)

    def _clear_link_fault(self) -> None:
        """Forget a stored receive-side fault so that reset() can check whether the link works now (backends)."""

    # --- readouts -----------------------------------------------------------------------------------------------
    def pose(self) -> tuple[float, float, float, float]:
        """Odometry pose (x_m, y_m, yaw_rad, stamp_s); stamp is the host's monotonic receive time."""
        fb = self._feedback()
        if fb is None:
            raise BridgeError(f"{self.backend_name}: no odometry received yet; check that the base is on and its "
                              f"link up (`dynam3d base status`)")
        return fb.x_m, fb.y_m, math.atan2(math.sin(fb.yaw_rad), math.cos(fb.yaw_rad)), fb.stamp_s

    def status(self) -> BaseStatus:
        fb = self._feedback()
        now = time.monotonic()
        self.health.feedback_age_s = float("inf") if fb is None else now - fb.stamp_s
        self.health.up = self.health.feedback_age_s <= self.limits.feedback_stale_s
        with self._cv:
            moving = self._job is not None or self._velocity is not None
        return BaseStatus(
            backend=self.backend_name,
            mode=fb.mode if fb else "unknown",
            estop=bool(fb and fb.estop),
            rc_override=bool(fb and fb.rc_override),
            bumper=bool(fb and fb.bumper),
            hazard=bool(fb and fb.hazard),
            battery_v=fb.battery_v if fb else float("nan"),
            error_code=fb.error_code if fb else 0,
            latched=self.safety.latched,
            moving=moving,
            link=self.health,
            latch_detail=self.safety.latch_detail,
            clips=self.safety.clip_count,
            clamps=self.safety.clamp_count,
            last_clamp=self.safety.last_clamp,
            heading_source=fb.heading_source if fb else "",
        )
