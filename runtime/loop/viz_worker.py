"""The view's logging thread: the control loop hands a step's snapshot over and never waits for the viewer.

A bounded queue sits between the loop and one daemon thread that does the rerun work (conversion to Arrow, the file
and the stream). When the thread falls behind the queue is full and the loop's item is dropped (counted, reported in
the run summary): a slow laptop, a viewer that connects or leaves, or a dead stream changes nothing on the robot.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)
_END = object()


class VizWorker:
    """One logging thread fed by a bounded queue; `submit` never blocks."""

    def __init__(self, draw: Callable[[Any], None], capacity: int = 4, name: str = "viz-log") -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self._draw = draw
        self._queue: queue.Queue = queue.Queue(maxsize=capacity)
        self.submitted = 0
        self.logged = 0
        self.dropped = 0
        self.failed = 0
        self.draw_cpu_s = 0.0  # the logging thread's own CPU time: what the view costs, off the control thread
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def idle(self) -> bool:
        """True when nothing waits in the queue (the loop may take a costlier snapshot then)."""
        return self._queue.empty()

    def submit(self, item: Any) -> bool:
        """Queue `item` for the thread; False (and counted as dropped) when the queue is full."""
        self.submitted += 1
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1
            return False
        return True

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _END:
                return
            t0 = time.thread_time()
            try:
                self._draw(item)
                self.logged += 1
            except Exception as exc:  # the view must never take the robot down: count, say it once
                self.failed += 1
                if self.failed == 1:
                    log.warning("viz: logging a step failed (%s: %s); the run goes on", type(exc).__name__, exc)
            finally:
                self.draw_cpu_s += time.thread_time() - t0

    def close(self, timeout_s: float = 10.0) -> None:
        """Log what is queued (up to `timeout_s`), then stop the thread."""
        try:
            self._queue.put(_END, timeout=timeout_s)
        except queue.Full:
            log.warning("viz: the logging thread did not drain in %.0f s; the rest of the view is dropped", timeout_s)
            return
        self._thread.join(timeout_s)

    def stats(self) -> dict[str, int | float]:
        """For the run summary: items handed over, logged, dropped at a full queue, failed to log; the thread's CPU
        time per logged item (ms)."""
        return {"submitted": self.submitted, "logged": self.logged, "dropped": self.dropped, "failed": self.failed,
                "draw_cpu_ms_mean": round(self.draw_cpu_s * 1e3 / max(1, self.logged + self.failed), 3)}
