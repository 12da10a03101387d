"""`MotionBase`: the motion interface every backend implements, with the shared control loop.

The loop runs in its own thread at the limits's control period. It executes discrete motions closed-loop on the
backend's feedback, applies the safety layer on every tick, and sends the velocity command itself (never a kernel
periodic task), so a hung or killed host lets the base's own command timeout fire. Backends only move bytes:
`_open`, `_close`, `_enable`, `_clear_errors`, `_write_velocity` and `_feedback`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

from firmware_bridge.errors import BridgeError, LinkError, ResetRefused
from firmware_bridge.limits import BaseLimits, get_base_limits
from firmware_bridge.motion import DiscreteMotion, MotionProfile, nominal_duration_s
from firmware_bridge.safety import SafetyLayer
from firmware_bridge.types import LATCHING_REASONS, BaseStatus, Feedback, LinkHealth, MotionResult, Reason

log = logging.getLogger(__name__)

ZERO_TICKS_AFTER_STOP = 5  # zero commands sent after a motion ends or a stop, before the bridge goes silent


@dataclass
class _Job:
    kind: str
    requested: float
    commanded: float
    clipped: bool
    created_s: float
    done: threading.Event
    motion: DiscreteMotion | None = None
    start_progress: float = 0.0
    result: MotionResult | None = None


class MotionBase(ABC):
    """Turn, forward, stop, reset, pose and status of a mobile base; a context manager whose exit stops the base."""

    backend_name = "abstract"

    def __init__(self, limits: str | BaseLimits = "test") -> None:
        self.limits = get_base_limits(limits)
        self.safety = SafetyLayer(self.limits)
        self.health = LinkHealth()
        self._cv = threading.Condition()
        self._wire_lock = threading.Lock()
        self._job: _Job | None = None
        self._velocity: tuple[float, float] | None = None
        self._intent_s = time.monotonic()
        self._zero_ticks = 0
        self._running = False
        self._thread: threading.Thread | None = None
        self.deadman_trips = 0
        self.last_command: tuple[float, float] | None = None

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
        job = _Job(kind, float(amount), commanded, clipped, now, threading.Event())
        with self._cv:
            if self.safety.latched is not None:
                return MotionResult(
                    False, Reason.LATCHED, kind, float(amount), commanded, 0.0, 0.0,
                    clipped=clipped, detail=f"latched by {self.safety.latched}; call reset()",
                )  # fmt: skip
            self._preempt_locked(now)
            self._velocity = None
            self._job = job
            self._intent_s = now
            self._cv.notify_all()
        # the waiting caller is the live intent: it renews the deadman while it waits
        while not job.done.wait(0.05):
            self.renew()
        assert job.result is not None
        return job.result

    # --- velocity mode ------------------------------------------------------------------------------------------
    def drive(self, linear_mps: float, angular_radps: float) -> tuple[float, float]:
        """Hold a velocity until the next call; it lapses (zero, then silence) unless renewed within
        `command_timeout_s`. Returns the clamped command. Raises BridgeError while a stop is latched."""
        v, w = self.safety.clamp_velocity(float(linear_mps), float(angular_radps))
        with self._cv:
            if self.safety.latched is not None:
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
    def stop(self) -> None:
        """Cancel any motion, send zero now and for a few periods, and latch until `reset()`."""
        with self._cv:
            now = time.monotonic()
            self.safety.latch(Reason.STOPPED, "stop() called")
            self._preempt_locked(now)
            self._velocity = None
            self._zero_ticks = ZERO_TICKS_AFTER_STOP
        if self._running:
            self._send(0.0, 0.0)

    def reset(self) -> None:
        """Clear a latched stop after checking its cause is gone; clear base errors and re-enable command mode."""
        fb = self._feedback()
        now = time.monotonic()
        if fb is None or now - fb.stamp_s > self.limits.feedback_stale_s:
            raise ResetRefused(f"{self.backend_name}: no fresh feedback from the base; check the link before reset()")
        if fb.estop:
            raise ResetRefused(f"{self.backend_name}: the base's e-stop is engaged; release it, then reset()")
        if fb.bumper or fb.hazard:
            raise ResetRefused(f"{self.backend_name}: bumper, cliff or wheel-drop still active; clear it, then reset()")
        with self._wire_lock:
            self._clear_errors()
            self._enable()
        deadline = now + self.limits.ready_timeout_s
        while time.monotonic() < deadline:
            fb = self._feedback()
            if fb is not None and fb.ready and not fb.rc_override and not fb.error_code & self.limits.error_mask:
                break
            time.sleep(self.limits.control_period_s)
        else:
            raise ResetRefused(
                f"{self.backend_name}: the base did not return to command mode within {self.limits.ready_timeout_s}"
                " s (RC transmitter still in control, or an error code persists)"
            )
        self.safety.release()
        log.info("%s: latch released by reset()", self.backend_name)

    # --- readouts -----------------------------------------------------------------------------------------------
    def pose(self) -> tuple[float, float, float, float]:
        """Odometry pose (x_m, y_m, yaw_rad, stamp_s); stamp is the host's monotonic receive time."""
        fb = self._feedback()
        if fb is None:
            raise BridgeError(f"{self.backend_name}: no odometry received yet")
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
        )

    # --- the control loop ---------------------------------------------------------------------------------------
    def _preempt_locked(self, now: float) -> None:
        if self._job is not None:
            self._finish_locked(self._job, Reason.PREEMPTED, now, self._feedback(), "a new command or stop()")

    def _finish_locked(self, job: _Job, reason: str, now: float, fb: Feedback | None, detail: str = "") -> None:
        achieved = self._progress(job, fb) if (fb is not None and job.motion is not None) else 0.0
        ok = reason == Reason.DONE and not job.clipped
        if reason == Reason.DONE and job.clipped:
            reason, detail = Reason.LIMIT, f"clipped from {job.requested:.4f} to the limits limit {job.commanded:.4f}"
        job.result = MotionResult(
            ok, reason, job.kind, job.requested, job.commanded, achieved, now - job.created_s,
            measured=True, clipped=job.clipped, detail=detail,
        )  # fmt: skip
        if reason in LATCHING_REASONS:
            self.safety.latch(reason, detail)
        if self._job is job:
            self._job = None
        self._zero_ticks = ZERO_TICKS_AFTER_STOP
        job.done.set()
        log.debug("%s %s: %s", self.backend_name, job.kind, job.result.as_dict())

    @staticmethod
    def _progress(job: _Job, fb: Feedback) -> float:
        value = fb.distance_m if job.kind == "forward" else fb.yaw_rad
        return value - job.start_progress

    def _axis(self, kind: str) -> MotionProfile:
        p = self.limits
        if kind == "forward":
            return MotionProfile(p.max_linear_mps, p.max_linear_accel_mps2, p.min_linear_mps, p.distance_tol_m)
        return MotionProfile(p.max_angular_radps, p.max_angular_accel_radps2, p.min_angular_radps, p.angle_tol_rad)

    def _tick(self, now: float, dt: float) -> tuple[float, float] | None:
        """One control period: decide the command (None = stay silent). Called with self._cv held."""
        fb = self._feedback()
        job = self._job
        link_fault = self._link_fault()
        if link_fault is not None and (job is not None or self._velocity is not None):
            if job is not None:
                self._finish_locked(job, Reason.LINK_DOWN, now, fb, link_fault)
            self.safety.latch(Reason.LINK_DOWN, link_fault)
            self._velocity = None
            return 0.0, 0.0
        if job is not None:
            if job.motion is None:  # waiting for the base to report command mode
                fault = self.safety.check_feedback(fb, now)
                if fb is not None and fault is None and fb.ready:
                    axis = self._axis(job.kind)
                    timeout = self.limits.timeout_factor * nominal_duration_s(job.commanded, axis.v_max, axis.a_max)
                    job.motion = DiscreteMotion(
                        job.commanded, axis, timeout + self.limits.timeout_margin_s, self.limits.stall_window_s, now
                    )
                    job.start_progress = fb.distance_m if job.kind == "forward" else fb.yaw_rad
                elif now - job.created_s > self.limits.ready_timeout_s:
                    reason, detail = fault if fault else (Reason.NOT_READY, f"base mode {fb.mode if fb else '?'}")
                    self._finish_locked(job, reason, now, fb, detail)
                    return 0.0, 0.0
                else:
                    return None
            fault = self.safety.check_feedback(fb, now)
            if fault is not None:
                self._finish_locked(job, fault[0], now, fb, fault[1])
                return 0.0, 0.0
            if now - self._intent_s > self.limits.command_timeout_s:
                self.deadman_trips += 1
                self._finish_locked(job, Reason.DEADMAN, now, fb, "host intent not renewed")
                return 0.0, 0.0
            assert fb is not None
            speed_fb = fb.linear_mps if job.kind == "forward" else fb.angular_radps
            cmd, outcome = job.motion.step(self._progress(job, fb), speed_fb, now, dt)
            if outcome is not None:
                self._finish_locked(job, outcome, now, fb)
                return 0.0, 0.0
            return (cmd, 0.0) if job.kind == "forward" else (0.0, cmd)
        if self._velocity is not None:
            fault = self.safety.check_feedback(fb, now)
            if fault is not None:
                self.safety.latch(*fault)
                self._velocity = None
                self._zero_ticks = ZERO_TICKS_AFTER_STOP
                return 0.0, 0.0
            if now - self._intent_s > self.limits.command_timeout_s:
                self.deadman_trips += 1
                log.warning("%s: deadman, no intent for %.0f ms: zero, then silent",
                            self.backend_name, (now - self._intent_s) * 1000)  # fmt: skip
                self._velocity = None
                self._zero_ticks = ZERO_TICKS_AFTER_STOP
                return 0.0, 0.0
            return self._velocity
        if self._zero_ticks > 0:
            self._zero_ticks -= 1
            return 0.0, 0.0
        return None

    def _send(self, v: float, w: float) -> bool:
        v, w = self.safety.clamp_velocity(v, w)
        try:
            with self._wire_lock:
                self._write_velocity(v, w)
            self.health.frames_tx += 1
            self.last_command = (v, w)
            return True
        except LinkError as exc:
            self.health.send_errors += 1
            self.health.last_error = str(exc)
            log.error("%s: send failed: %s", self.backend_name, exc)
            return False

    def _loop(self) -> None:
        period = self.limits.control_period_s
        next_t = time.monotonic()
        last = next_t
        while self._running:
            now = time.monotonic()
            with self._cv:
                cmd = self._tick(now, max(now - last, 1e-3))
            last = now
            if cmd is not None and not self._send(*cmd):
                with self._cv:  # never spin on send: abort, latch, go silent
                    if self._job is not None:
                        self._finish_locked(self._job, Reason.LINK_DOWN, now, self._feedback(), self.health.last_error)
                    self._velocity = None
                    self._zero_ticks = 0
                    self.safety.latch(Reason.LINK_DOWN, self.health.last_error)
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:  # fell behind (loaded machine): re-anchor instead of bursting
                next_t = time.monotonic()
                delay = 0.0
            if delay > 0:
                time.sleep(delay)
