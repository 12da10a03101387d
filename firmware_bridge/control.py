"""The guarded control loop shared by every backend (mixed into `MotionBase`).

One thread runs `_tick` at the control period. Every tick, under one condition lock, it reads the latch, acts on stop
requests (a signal handler only bumps a counter), checks for a host freeze (a control-loop gap or a feedback-arrival
gap longer than the staleness bound latches `host_stalled`), then decides the command. Any exception in a tick sends
zero, latches `internal` naming the exception and wakes the waiting caller. `_send` is the only path to the wire: under
the wire lock it refuses to put a non-zero command out after a stop (sequence number), while a stop is latched, or
when the tick that computed it is older than the staleness bound (the host froze between deciding and sending).
A speed cap (`MotionBase.set_speed_cap`, the collision monitor's slow zone) bounds the linear command of the tick after
it is set; the motion's ramp then continues from the capped speed, within the acceleration limit, when it is raised.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import traceback
from dataclasses import dataclass

from firmware_bridge.errors import LinkError
from firmware_bridge.motion import DiscreteMotion, MotionProfile, nominal_duration_s
from firmware_bridge.types import LATCHING_REASONS, Feedback, MotionResult, Reason

log = logging.getLogger(__name__)

ZERO_TICKS_AFTER_STOP = 5  # zero commands sent after a motion ends or a stop, before the bridge goes silent
WAIT_MARGIN_S = 1.0  # the caller's wait = ready timeout + motion timeout + this, then the job is abandoned


@dataclass
class Job:
    """One discrete motion from admission to result; `done` wakes the waiting caller."""

    kind: str
    requested: float
    commanded: float
    clipped: bool
    created_s: float
    done: threading.Event
    motion: DiscreteMotion | None = None
    start_progress: float = 0.0
    result: MotionResult | None = None


class ControlLoop:
    """The control thread's half of `MotionBase` (state is created in `MotionBase.__init__`)."""

    # --- timing -------------------------------------------------------------------------------------------------
    def _axis(self, kind: str) -> MotionProfile:
        p = self.limits
        if kind == "forward":
            return MotionProfile(p.max_linear_mps, p.max_linear_accel_mps2, p.min_linear_mps, p.distance_tol_m)
        return MotionProfile(p.max_angular_radps, p.max_angular_accel_radps2, p.min_angular_radps, p.angle_tol_rad)

    def _motion_timeout_s(self, kind: str, amount: float) -> float:
        axis = self._axis(kind)
        nominal = nominal_duration_s(amount, axis.v_max, axis.a_max)
        return self.limits.timeout_factor * nominal + self.limits.timeout_margin_s

    def _wait_bound_s(self, job: Job) -> float:
        """How long the caller waits for a result before it abandons the job as `internal` (a speed cap can make the
        running motion's timeout grow; the wait grows with it)."""
        motion_s = self._motion_timeout_s(job.kind, job.commanded)
        if job.motion is not None:
            motion_s = max(motion_s, job.motion.timeout_s + max(0.0, job.motion.started_s - job.created_s))
        return self.limits.ready_timeout_s + motion_s + WAIT_MARGIN_S

    # --- feedback arrival (called by the backends' receive threads) ----------------------------------------------
    def _note_arrival(self, now: float) -> None:
        """A decoded feedback frame arrived: keep the largest arrival gap for the next tick's freeze check."""
        last = self._last_arrival_s
        self._last_arrival_s = now
        if last is not None and now - last > self._arrival_gap_s:
            self._arrival_gap_s = now - last

    # --- jobs ---------------------------------------------------------------------------------------------------
    def _preempt_locked(self, now: float, reason: str = Reason.PREEMPTED, detail: str = "a new command or stop()"):
        if self._job is not None:
            self._finish_locked(self._job, reason, now, self._safe_feedback(), detail)

    def _safe_feedback(self) -> Feedback | None:
        try:
            return self._feedback()
        except Exception:  # the feedback path itself may be what failed
            return None

    def _finish_locked(self, job: Job, reason: str, now: float, fb: Feedback | None, detail: str = "") -> None:
        try:
            achieved = self._progress(job, fb) if (fb is not None and job.motion is not None) else 0.0
            ok = reason == Reason.DONE and not job.clipped
            if reason == Reason.DONE and job.clipped:
                reason, detail = Reason.LIMIT, f"clipped from {job.requested:.4f} to the limit {job.commanded:.4f}"
            job.result = MotionResult(
                ok, reason, job.kind, job.requested, job.commanded, achieved, now - job.created_s,
                measured=True, clipped=job.clipped, detail=detail,
            )  # fmt: skip
            if reason in LATCHING_REASONS:
                self.safety.latch(reason, detail)
        finally:
            if job.result is None:
                job.result = MotionResult(False, Reason.INTERNAL, job.kind, job.requested, job.commanded, 0.0,
                                          now - job.created_s, measured=False, clipped=job.clipped, detail=detail)
                self.safety.latch(Reason.INTERNAL, detail)
            if self._job is job:
                self._job = None
            if self.safety.latched is not None:
                self._latch_seen = True  # zeros are scheduled here; the latch branch must not add more
            self._zero_ticks = max(self._zero_ticks, ZERO_TICKS_AFTER_STOP)
            job.done.set()
        log.debug("%s %s: %s", self.backend_name, job.kind, job.result.as_dict())

    @staticmethod
    def _progress(job: Job, fb: Feedback) -> float:
        value = fb.distance_m if job.kind == "forward" else fb.yaw_rad
        return value - job.start_progress

    # --- one tick -----------------------------------------------------------------------------------------------
    def _halt_locked(self, reason: str, detail: str, now: float, fb: Feedback | None) -> tuple[float, float]:
        """Latch `reason`, end the job and the held velocity, and schedule zeros."""
        self.safety.latch(reason, detail)
        if self._job is not None:
            self._finish_locked(self._job, reason, now, fb, detail)
        self._velocity = None
        self._zero_ticks = max(self._zero_ticks, ZERO_TICKS_AFTER_STOP)
        self._latch_seen = True
        return 0.0, 0.0

    def _check_latch_locked(self, now: float, gap_s: float) -> tuple[float, float] | None:
        """Stop requests, the latch and freezes, read on every tick; returns zero when the tick must not move."""
        if self._stops != self._stops_handled:
            self._stops_handled = self._stops
            self.safety.latch(Reason.STOPPED, "stop requested")
        arrival_gap, self._arrival_gap_s = self._arrival_gap_s, 0.0
        active = self._job is not None or self._velocity is not None
        bound = self.limits.feedback_stale_s
        if active and self.safety.latched is None and max(gap_s, arrival_gap) > bound:
            self.freezes += 1
            which = (f"control loop did not run for {gap_s * 1000:.0f} ms" if gap_s > bound
                     else f"feedback arrived after a {arrival_gap * 1000:.0f} ms gap")  # fmt: skip
            detail = f"{which} (> {bound * 1000:.0f} ms): host froze"
            return self._halt_locked(Reason.HOST_STALLED, detail, now, self._safe_feedback())
        latched = self.safety.latched
        if latched is None:
            self._latch_seen = False
            return None
        if self._job is not None or self._velocity is not None:
            detail = f"latched by {latched}: {self.safety.latch_detail}"
            if self._job is not None:
                self._finish_locked(self._job, latched, now, self._safe_feedback(), detail)
            self._velocity = None
            self._zero_ticks = max(self._zero_ticks, ZERO_TICKS_AFTER_STOP)
        if not self._latch_seen:
            self._latch_seen = True
            if self._zero_ticks == 0:
                self._zero_ticks = ZERO_TICKS_AFTER_STOP
        return self._zeros_or_silence()

    def _zeros_or_silence(self) -> tuple[float, float] | None:
        if self._zero_ticks > 0:
            self._zero_ticks -= 1
            return 0.0, 0.0
        return None

    def _tick(self, now: float, dt: float, gap_s: float = 0.0) -> tuple[float, float] | None:
        """One control period: decide the command (None = stay silent). Called with self._cv held."""
        held = self._check_latch_locked(now, gap_s)
        if held is not None or self.safety.latched is not None:
            return held
        fb = self._feedback()
        job = self._job
        link_fault = self._link_fault()
        if link_fault is not None and (job is not None or self._velocity is not None):
            return self._halt_locked(Reason.LINK_DOWN, link_fault, now, fb)
        if job is not None:
            return self._tick_job(job, fb, now, dt)
        if self._velocity is not None:
            fault = self.safety.check_feedback(fb, now)
            if fault is not None:
                return self._halt_locked(*fault, now, fb)
            if now - self._intent_s > self.limits.command_timeout_s:
                self.deadman_trips += 1
                log.warning("%s: deadman, no intent for %.0f ms: zero, then silent",
                            self.backend_name, (now - self._intent_s) * 1000)  # fmt: skip
                self._velocity = None
                self._zero_ticks = ZERO_TICKS_AFTER_STOP
                return 0.0, 0.0
            v, w = self._velocity
            cap = self._speed_cap_mps
            return (v if cap is None else max(-cap, min(cap, v)), w)
        return self._zeros_or_silence()

    def _tick_job(self, job: Job, fb: Feedback | None, now: float, dt: float) -> tuple[float, float] | None:
        if job.motion is None:  # waiting for the base to report command mode
            fault = self.safety.check_feedback(fb, now)
            if fb is not None and fault is None and fb.ready:
                job.motion = DiscreteMotion(job.commanded, self._axis(job.kind),
                                            self._motion_timeout_s(job.kind, job.commanded),
                                            self.limits.stall_window_s, now)  # fmt: skip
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
        cap = self._speed_cap_mps
        if job.kind == "forward" and cap is not None and abs(cmd) > cap:
            cmd = math.copysign(cap, cmd)
            job.motion.v_cmd = cmd  # the ramp goes on from the capped speed when the cap is raised
            self.capped_ticks += 1
        return (cmd, 0.0) if job.kind == "forward" else (0.0, cmd)

    # --- the wire -----------------------------------------------------------------------------------------------
    def _send(self, v: float, w: float, seq: int | None = None, tick_s: float | None = None,
              lock_timeout_s: float = -1) -> bool:  # fmt: skip
        """Put one command on the wire. A non-zero command becomes zero when a stop came after it was decided
        (`seq`), a stop is latched, or its tick is older than the staleness bound. Returns False on LinkError."""
        if not self._wire_lock.acquire(timeout=lock_timeout_s):
            return False  # a signal handler in the thread that holds the wire: the loop sends zero next period
        try:
            if v != 0.0 or w != 0.0:
                now = time.monotonic()
                if tick_s is not None and now - tick_s > self.limits.feedback_stale_s:
                    self.freezes += 1
                    self.safety.latch(Reason.HOST_STALLED, f"command decided {(now - tick_s) * 1000:.0f} ms before "
                                      "it could be sent: host froze")  # fmt: skip
                if (seq is not None and seq != self._stops) or self.safety.latched is not None:
                    v = w = 0.0
            v, w = self.safety.clamp_velocity(v, w)
            self._write_velocity(v, w)
            self.health.frames_tx += 1
            self.last_command = (v, w)
            return True
        except LinkError as exc:
            self.health.send_errors += 1
            self.health.last_error = str(exc)
            log.error("%s: send failed: %s", self.backend_name, exc)
            return False
        finally:
            self._wire_lock.release()

    def _send_zero_quietly(self, lock_timeout_s: float = 0.1) -> None:
        try:
            self._send(0.0, 0.0, lock_timeout_s=lock_timeout_s)
        except Exception as exc:  # the zero path failing is logged; the base's own timeout is the next layer
            log.error("%s: could not send zero: %s: %s", self.backend_name, type(exc).__name__, exc)

    def _internal_fault(self, exc: BaseException, where: str = "control loop") -> None:
        """An unexpected exception: zero on the wire, latch `internal` naming it, wake the caller."""
        self.internal_faults += 1
        detail = f"{type(exc).__name__}: {exc} (in the {where})"
        if self.internal_faults in (1, 10, 100) or self.internal_faults % 1000 == 0:
            log.error("%s: %s; zero sent, latched 'internal'\n%s", self.backend_name, detail,
                      "".join(traceback.format_exception(exc)))  # fmt: skip
        if self._cv.acquire(timeout=0.5):
            try:
                self._halt_locked(Reason.INTERNAL, detail, time.monotonic(), None)
            finally:
                self._cv.release()
        else:  # the lock is held by a stuck tick: latch and wake the caller without it
            self.safety.latch(Reason.INTERNAL, detail)
            job = self._job
            if job is not None:
                self._finish_locked(job, Reason.INTERNAL, time.monotonic(), None, detail)
        self._send_zero_quietly()

    def _loop(self) -> None:
        period = self.limits.control_period_s
        next_t = time.monotonic()
        last = next_t
        while self._running:
            now = time.monotonic()
            try:
                with self._cv:
                    cmd = self._tick(now, max(now - last, 1e-3), now - last)
                    seq = self._stops
                if cmd is not None and not self._send(*cmd, seq=seq, tick_s=now):
                    with self._cv:  # never spin on send: abort, latch, go silent
                        self._halt_locked(Reason.LINK_DOWN, self.health.last_error, now, self._safe_feedback())
                        self._zero_ticks = 0
            except Exception as exc:  # the guard: no exception ends this thread while the base may move
                self._internal_fault(exc)
            last = now
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:  # fell behind (loaded machine): re-anchor instead of bursting
                next_t = time.monotonic()
                delay = 0.0
            if delay > 0:
                time.sleep(delay)
