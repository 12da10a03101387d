"""Named stage timers for the loop, their summary table, a Chrome trace and a per-step PNG chart."""

from runtime.profiling.timers import StageTimer

__all__ = ["StageTimer"]
