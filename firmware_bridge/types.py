"""Result and status records of the motion interface, and the vocabulary of reasons a motion ends."""

from __future__ import annotations

from dataclasses import dataclass, field


class Reason:
    """Why a motion ended. Plain strings so results serialise to JSON as they are."""

    DONE = "done"
    ESTOP = "e-stopped"
    RC_OVERRIDE = "rc_override"
    FEEDBACK_STALE = "feedback_stale"
    STALLED = "stalled"
    TIMEOUT = "timeout"
    PREEMPTED = "preempted"
    LINK_DOWN = "link_down"
    LIMIT = "limit"
    BUMPER = "bumper"
    HAZARD = "hazard"  # cliff or wheel drop
    BASE_ERROR = "base_error"
    DEADMAN = "deadman"
    STOPPED = "stopped"  # latched by stop()
    LATCHED = "latched"  # refused: a previous stop is latched until reset()
    NOT_READY = "not_ready"  # the base never entered command mode
    INTERNAL = "internal"  # an exception in the control loop (named in the detail), or the loop died
    HOST_STALLED = "host_stalled"  # the host froze: a control-loop or feedback-arrival gap beyond the staleness bound


# Reasons after which nothing moves again until reset(). DONE, LIMIT and PREEMPTED-by-a-new-command do not latch.
LATCHING_REASONS = frozenset(
    {
        Reason.ESTOP,
        Reason.RC_OVERRIDE,
        Reason.FEEDBACK_STALE,
        Reason.STALLED,
        Reason.TIMEOUT,
        Reason.LINK_DOWN,
        Reason.BUMPER,
        Reason.HAZARD,
        Reason.BASE_ERROR,
        Reason.DEADMAN,
        Reason.NOT_READY,
        Reason.INTERNAL,
        Reason.HOST_STALLED,
    }
)


@dataclass(frozen=True)
class MotionResult:
    """What a discrete motion did. Amounts are metres for `forward`, radians for `turn` (signed as commanded).

    `requested` is what the caller asked; `commanded` what the safety layer let through (differs when clipped);
    `achieved` what the base's feedback says happened; `error_abs` = |commanded - achieved|. `measured` is False when
    completion was only estimated from timing (open loop).
    """

    ok: bool
    reason: str
    kind: str  # "forward" | "turn"
    requested: float
    commanded: float
    achieved: float
    duration_s: float
    measured: bool = True
    clipped: bool = False
    detail: str = ""

    @property
    def error_abs(self) -> float:
        return abs(self.commanded - self.achieved)

    def as_dict(self) -> dict:
        return {
            "ok": self.ok,
            "reason": self.reason,
            "kind": self.kind,
            "requested": self.requested,
            "commanded": self.commanded,
            "achieved": self.achieved,
            "error_abs": self.error_abs,
            "duration_s": self.duration_s,
            "measured": self.measured,
            "clipped": self.clipped,
            "detail": self.detail,
        }


@dataclass
class LinkHealth:
    """Counters of the wire: frames each way, frames rejected (bad length, checksum, decode) and send failures."""

    frames_rx: int = 0
    frames_tx: int = 0
    bad_frames: int = 0  # wrong length, CAN-FD, undecodable, malformed SLCAN line, bad checksum
    unknown_frames: int = 0
    implausible: int = 0  # decoded but rejected: odometry jumps beyond what the base can do in one period
    counter_errors: int = 0  # 0x211 rolling counter stuck (a repeated count is stale feedback) or skipping
    send_errors: int = 0
    feedback_age_s: float = float("inf")
    up: bool = False
    last_error: str = ""


@dataclass
class BaseStatus:
    """A snapshot of the base: its mode, safety inputs, battery, error code, the bridge latch and link health."""

    backend: str
    mode: str  # "standby" | "can" | "uart" | "rc" | "serial" | "unknown"
    estop: bool
    rc_override: bool
    bumper: bool
    hazard: bool
    battery_v: float
    error_code: int
    latched: str | None  # the reason of the latched stop, None when free to move
    moving: bool
    link: LinkHealth = field(default_factory=LinkHealth)
    latch_detail: str = ""
    clips: int = 0  # forward/turn requests clipped to the per-command limit
    clamps: int = 0  # velocity commands clamped to the speed limits (drive() or the last line before the wire)
    last_clamp: str = ""
    heading_source: str = ""

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["link"] = dict(self.link.__dict__)
        return d


@dataclass(frozen=True)
class Feedback:
    """The backend's latest decoded feedback, in SI units, stamped with the host's monotonic receive time.

    `distance_m` is the accumulated mean wheel travel and `yaw_rad` the accumulated (unwrapped) heading; the motion
    controller measures progress as differences of these. x/y are dead-reckoned odometry in the odometry frame.
    """

    stamp_s: float
    distance_m: float
    yaw_rad: float
    x_m: float
    y_m: float
    linear_mps: float
    angular_radps: float
    mode: str = "unknown"
    estop: bool = False
    rc_override: bool = False
    bumper: bool = False
    hazard: bool = False
    battery_v: float = float("nan")
    error_code: int = 0
    ready: bool = True  # the base accepts motion commands (AgileX: in CAN command mode)
    heading_source: str = ""  # where yaw_rad comes from: base_rate | gyro | wheels
