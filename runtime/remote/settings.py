"""`[remote]` of a robot file: who the robot is, which server it trusts, and the bounds of the exchange.

Only `dynam3d run --remote` reads it; a robot file without the section gets these defaults.
"""

from __future__ import annotations

from dataclasses import dataclass

from runtime.errors import ConfigError


@dataclass(frozen=True)
class RemoteConfig:
    """`robot_id` names this robot to the server (empty: the robot file's `name`); decisions are accepted only from
    `server_id`. The robot waits up to `server_lost_s` for a lost server (base at rest) before it ends the episode
    with `halted:server_lost`; a decision whose frame is older than `decision_max_age_s` is discarded; one step may
    take the server up to `step_timeout_s`."""

    robot_id: str = ""
    server_id: str = "workstation"
    server_lost_s: float = 10.0
    decision_max_age_s: float = 30.0
    step_timeout_s: float = 120.0
    jpeg_quality: int = 90

    def __post_init__(self) -> None:
        from runtime.remote.codec import check_jpeg_quality
        from runtime.remote.transport import check_id

        for name in ("server_lost_s", "decision_max_age_s", "step_timeout_s"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise ConfigError(f"[remote] {name} must be a number > 0, got {value!r}")
        check_jpeg_quality(self.jpeg_quality)
        if self.robot_id:
            check_id(self.robot_id, "[remote] robot_id")
        check_id(self.server_id, "[remote] server_id")
