"""Writing to a serial file descriptor without false timeouts, and rate-limited error logs for receive paths.

pyserial's `write(timeout=...)` raises `SerialTimeoutException` when its deadline has passed after `os.write` already
put every byte out (a busy thread holding the GIL is enough), which a bridge must not read as a dead link. `write_all`
reports a timeout only when bytes are still unsent at the deadline.
"""

from __future__ import annotations

import logging
import os
import select
import time

from firmware_bridge.errors import LinkError


def write_all(fd: int, data: bytes, timeout_s: float, what: str) -> None:
    """Write every byte of `data` to a non-blocking `fd`; LinkError only if some are unsent after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    view = memoryview(data)
    while view:
        try:
            n = os.write(fd, view)
            view = view[n:]
        except BlockingIOError:
            pass
        except OSError as exc:
            raise LinkError(f"{what}: write failed: {exc}") from exc
        if view:
            left = deadline - time.monotonic()
            if left <= 0:
                raise LinkError(f"{what}: write timed out with {len(view)} of {len(data)} bytes unsent")
            select.select([], [fd], [], min(left, 0.005))


class RateLimitedLog:
    """Log the 1st, 10th, 100th, ... occurrence of an error (and every 10000th), with the running count."""

    def __init__(self, logger: logging.Logger, level: int = logging.ERROR) -> None:
        self.logger = logger
        self.level = level
        self.count = 0

    def __call__(self, msg: str) -> None:
        self.count += 1
        n = self.count
        if n in (1, 10, 100, 1000) or n % 10000 == 0:
            self.logger.log(self.level, "%s (%d so far; further ones not logged until the next power of ten)", msg, n)
