"""The view's rate cap: the loop hands over every step, a thread draws at most `max_hz` of them.

A step's snapshot waits in a one-item slot; a newer one replaces it (the replaced one is counted as dropped), so the
view always draws the newest state it has, never a backlog. The slot is drawn as soon as `1 / max_hz` has passed
since the last draw began, and at `close`, so once the robot stops the view shows its last step, not a stale one. A
robot step (tens of ms on a small build) is much shorter than a draw interval (a few Hz): most steps only replace
the slot, and the drawing work (and its share of the interpreter lock and the cores) is bounded by the rate, not by
the loop's speed.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)
DEFAULT_MAX_HZ = 4.0  # a live view a person can follow; a tiny build steps at ~25 Hz
_EMPTY = object()


class LatestSlot:
    """The rate cap's state, without a thread or a clock of its own (times are passed in, in seconds)."""

    def __init__(self, max_hz: float) -> None:
        if not (max_hz > 0 and math.isfinite(max_hz)):
            raise ValueError(f"max_hz must be a positive number, got {max_hz}")
        self.min_interval_s = 1.0 / max_hz
        self._item: Any = _EMPTY
        self._last_draw_s = -math.inf
        self.coalesced = 0  # items replaced by a newer one before they were drawn

    @property
    def pending(self) -> bool:
        return self._item is not _EMPTY

    def offer(self, item: Any) -> None:
        """Hold `item` for the next draw; a pending older item is dropped (counted)."""
        if self.pending:
            self.coalesced += 1
        self._item = item

    def due_in_s(self, now_s: float) -> float | None:
        """Seconds until the pending item may be drawn (0: now); None when nothing is pending."""
        if not self.pending:
            return None
        return max(0.0, self._last_draw_s + self.min_interval_s - now_s)

    def take(self, now_s: float) -> Any:
        """The pending item, the slot emptied and `now_s` remembered as the last draw's start."""
        if not self.pending:
            raise LookupError("nothing is pending")
        item, self._item = self._item, _EMPTY
        self._last_draw_s = now_s
        return item


class RateCappedWorker:
    """One drawing thread behind a `LatestSlot`; `submit` never blocks (a lock held for a few instructions)."""

    def __init__(self, draw: Callable[[Any], None], max_hz: float = DEFAULT_MAX_HZ, name: str = "viz-draw",
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._draw = draw
        self._slot = LatestSlot(max_hz)
        self._clock = clock
        self._cond = threading.Condition()
        self._closing = False
        self.submitted = 0
        self.logged = 0
        self.failed = 0
        self.draw_cpu_s = 0.0  # the drawing thread's own CPU time
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def min_interval_s(self) -> float:
        return self._slot.min_interval_s

    @property
    def dropped(self) -> int:
        """Items never drawn: replaced in the slot by a newer one."""
        return self._slot.coalesced

    def submit(self, item: Any) -> bool:
        """Hand `item` over; it replaces a pending one. Always True (the item is the newest the view has)."""
        with self._cond:
            self.submitted += 1
            self._slot.offer(item)
            self._cond.notify()
        return True

    def _next(self) -> Any:
        """Wait for the next item to draw (the pending one once due; at once when closing); `_EMPTY` to end."""
        with self._cond:
            while True:
                wait_s = self._slot.due_in_s(self._clock())
                if wait_s is None:
                    if self._closing:
                        return _EMPTY
                    self._cond.wait()
                elif wait_s == 0 or self._closing:
                    return self._slot.take(self._clock())
                else:
                    self._cond.wait(wait_s)

    def _run(self) -> None:
        while (item := self._next()) is not _EMPTY:
            t0 = time.thread_time()
            try:
                self._draw(item)
                self.logged += 1
            except Exception as exc:  # the view must never take the robot down: count, say it once
                self.failed += 1
                if self.failed == 1:
                    log.warning("viz: drawing a step failed (%s: %s); the run goes on", type(exc).__name__, exc)
            finally:
                self.draw_cpu_s += time.thread_time() - t0

    def close(self, timeout_s: float = 10.0) -> None:
        """Draw the pending item (the newest state) now, then stop the thread (waiting up to `timeout_s`)."""
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("viz: the drawing thread did not finish in %.0f s; the last step may be missing", timeout_s)

    def stats(self) -> dict[str, int | float]:
        """Items handed over, drawn, dropped (replaced by a newer one before their turn), failed; the thread's CPU
        time per drawn item (ms)."""
        return {"submitted": self.submitted, "logged": self.logged, "dropped": self.dropped, "failed": self.failed,
                "draw_cpu_ms_mean": round(self.draw_cpu_s * 1e3 / max(1, self.logged + self.failed), 3)}
