"""Arming: a real base makes its first motion only after an explicit "go" from the operator.

`dynam3d run` on a live camera opens the base, perceives and decides; before the first `turn` or `forward` reaches the
wire it waits for the operator: `--arm` on the command line, `[base] arm_at_start = true` in the robot file (a fenced
test area), or Enter pressed on the terminal. Without any of these and without a terminal the run is refused at start,
before anything opens, so a service or a script never drives a base nobody armed.
"""

from __future__ import annotations

import select
import sys
from collections.abc import Callable
from typing import Any, TextIO

from runtime.errors import ConfigError

ARMING_FIX = "pass --arm, run it on a terminal and press Enter when asked, or set [base] arm_at_start = true"


def armed_up_front(arm_flag: bool, robot_setting: bool) -> bool:
    """Armed before the episode starts: by `--arm` or by the robot file's `[base] arm_at_start`."""
    return bool(arm_flag or robot_setting)


def check_can_arm(armed: bool, stdin: TextIO | None = None) -> None:
    """At start, before the base opens: without an arming up front a terminal is needed to ask for one."""
    stdin = sys.stdin if stdin is None else stdin
    if not armed and not (stdin is not None and stdin.isatty()):
        raise ConfigError(f"the base is not armed and there is no terminal to ask; nothing was opened. To let it "
                          f"move: {ARMING_FIX}")


class ArmedBase:
    """A base whose first motion waits for the arming; everything else passes straight through to `base`."""

    def __init__(self, base: Any, armed: bool, ask: Callable[[], bool] | None = None) -> None:
        self._base = base
        self.armed = armed
        self._ask = ask or ask_on_terminal

    def _arm(self) -> None:
        if self.armed:
            return
        if not self._ask():
            raise ConfigError(f"the base was not armed (no Enter on the terminal); it did not move. {ARMING_FIX}")
        self.armed = True

    def forward(self, distance_m: float, *args: Any, **kwargs: Any) -> Any:
        self._arm()
        return self._base.forward(distance_m, *args, **kwargs)

    def turn(self, angle_rad: float, *args: Any, **kwargs: Any) -> Any:
        self._arm()
        return self._base.turn(angle_rad, *args, **kwargs)

    def __getattr__(self, name: str) -> Any:  # status, stop, request_stop, reset, odometry, close...
        return getattr(self._base, name)


def ask_on_terminal(stdin: TextIO | None = None, out: TextIO | None = None,
                    stop_requested: Callable[[], bool] = lambda: False) -> bool:
    """Print what is about to happen and wait for Enter; False when the input ends (Ctrl-D) first.

    Polls, so a Ctrl-C (which the loop turns into a stop request, not an exception) ends the wait too."""
    stdin = sys.stdin if stdin is None else stdin
    out = sys.stdout if out is None else out
    print("base ready and the first motion decided: clear the area, then press Enter to arm the base "
          "(Ctrl-C ends the run; nothing has moved)", file=out, flush=True)
    while not stop_requested():
        ready, _, _ = select.select([stdin], [], [], 0.2)
        if ready:
            return stdin.readline() != ""
    raise KeyboardInterrupt("stop requested before the base was armed")
