"""Trapezoidal closed-loop discrete motion: ramp up within the acceleration limit, cruise, brake on the
v <= sqrt(2 a |remaining|) curve, creep the last millimetres, settle, and judge completion on measured feedback."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field


def nominal_duration_s(amount: float, v_max: float, a_max: float) -> float:
    """Duration of a trapezoidal (or triangular) profile covering |amount| from rest to rest."""
    d = abs(amount)
    if d * a_max >= v_max * v_max:
        return d / v_max + v_max / a_max
    return 2.0 * math.sqrt(d / a_max)


@dataclass
class MotionProfile:
    """One axis (linear or angular) of the controller: limits and tolerance in that axis's SI unit."""

    v_max: float
    a_max: float
    v_min: float
    tol: float
    latency_s: float = 0.04  # feedback + command delay; the remaining amount is predicted this far ahead


@dataclass
class DiscreteMotion:
    """State of one running motion; `step()` is called once per control period with the measured progress."""

    target: float  # signed amount to cover (m or rad)
    axis: MotionProfile
    timeout_s: float
    stall_window_s: float
    started_s: float
    v_cmd: float = 0.0
    settling_since_s: float | None = None
    history: deque = field(default_factory=lambda: deque(maxlen=400))

    def step(self, progress: float, speed: float, now_s: float, dt_s: float) -> tuple[float, str | None]:
        """Return (speed command, outcome): outcome is None while running, else 'done', 'timeout' or 'stalled'."""
        ax = self.axis
        remaining = self.target - progress
        self.history.append((now_s, progress, abs(self.v_cmd)))
        if now_s - self.started_s > self.timeout_s:
            self.v_cmd = 0.0
            return 0.0, "timeout"
        band = ax.tol if self.settling_since_s is not None else 0.3 * ax.tol  # hysteresis: aim well inside tol
        if abs(remaining) <= band:
            self.v_cmd = 0.0
            if self.settling_since_s is None:
                self.settling_since_s = now_s
            # done once the base reports standstill (or after a short settle for bases with laggy speed feedback)
            if abs(speed) < 0.5 * ax.v_min or now_s - self.settling_since_s > 0.3:
                return 0.0, "done"
            return 0.0, None
        self.settling_since_s = None
        predicted = remaining - self.v_cmd * ax.latency_s
        if predicted * remaining <= 0:  # would reach the goal within the latency: creep only
            magnitude = ax.v_min
        else:
            brake = math.sqrt(2.0 * ax.a_max * max(abs(predicted) - 0.3 * ax.tol, 0.0))
            magnitude = max(ax.v_min, min(ax.v_max, brake))
        desired = math.copysign(magnitude, remaining)
        up = ax.a_max * dt_s
        if desired * self.v_cmd > 0 and abs(desired) < abs(self.v_cmd):
            v = desired  # braking along the curve (itself bounded by a_max)
        else:
            v = self.v_cmd + max(-up, min(up, desired - self.v_cmd))
            if desired * v < 0 and abs(v) < ax.v_min:  # passing through zero on a reversal
                v = 0.0
        if desired * v >= 0 and 0 < abs(v) < ax.v_min:
            v = math.copysign(ax.v_min, desired)
        self.v_cmd = v
        if self._stalled(now_s):
            self.v_cmd = 0.0
            return 0.0, "stalled"
        return v, None

    def _stalled(self, now_s: float) -> bool:
        """Commanded clearly non-zero over the whole window, but the measured progress moved < 20% of that."""
        if now_s - self.started_s < self.stall_window_s or len(self.history) < 3:
            return False
        window = [h for h in self.history if now_s - h[0] <= self.stall_window_s]
        if len(window) < 3 or now_s - window[0][0] < 0.8 * self.stall_window_s:
            return False
        if min(h[2] for h in window) < self.axis.v_min:
            return False  # settling or reversing: not a stall
        expected = sum(h[2] for h in window) / len(window) * (window[-1][0] - window[0][0])
        moved = abs(window[-1][1] - window[0][1])
        return expected > 4 * self.axis.tol and moved < 0.2 * expected
