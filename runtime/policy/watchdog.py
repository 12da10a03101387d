"""Stall watchdog around the LLM call: a step that runs past its bound is reported while it is still running.

The loop passes `on_stall` (e.g. "command the base to stop and hold") so the robot never coasts on the previous
command while the VLM is slow; `stalled` stays set for the step so the loop and the profiler can report it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from runtime.errors import ConfigError

log = logging.getLogger(__name__)


class StallWatchdog:
    """Context manager: if the body runs past `bound_s`, `on_stall(elapsed_s)` is called once from a timer thread."""

    def __init__(self, bound_s: float | None, on_stall: Callable[[float], None] | None = None,
                 what: str = "LLM call") -> None:
        if bound_s is not None and bound_s <= 0:
            raise ConfigError(f"stall bound must be > 0 seconds or None (off), got {bound_s}")
        self.bound_s = bound_s
        self.on_stall = on_stall
        self.what = what
        self.stalled = threading.Event()
        self.elapsed_s = 0.0
        self._timer: threading.Timer | None = None
        self._t0 = 0.0

    def _fire(self) -> None:
        self.stalled.set()
        elapsed = time.perf_counter() - self._t0
        log.warning("%s stalled: still running after %.2f s (bound %.2f s); base held stopped", self.what, elapsed,
                    self.bound_s)
        if self.on_stall is not None:
            try:
                self.on_stall(elapsed)
            except Exception:  # a failing callback must not kill the timer thread silently
                log.exception("stall callback failed")

    def __enter__(self) -> StallWatchdog:
        self.stalled.clear()
        self._t0 = time.perf_counter()
        if self.bound_s is not None:
            self._timer = threading.Timer(self.bound_s, self._fire)
            self._timer.daemon = True
            self._timer.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        self.elapsed_s = time.perf_counter() - self._t0
        if self.stalled.is_set():
            log.warning("%s finished after %.2f s (bound %.2f s)", self.what, self.elapsed_s, self.bound_s)
