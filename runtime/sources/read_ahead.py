"""`ReadAhead`: decodes the next frames of a recording on a worker thread while the loop works on the current one.

A TUM folder or an MCAP file spends milliseconds per frame decoding PNGs or zstd chunks inside `read`; on the robot the
camera's own reader thread does the equivalent, so a replay that decodes on the loop's thread would overstate the
step. The worker reads the wrapped source in order into a bounded queue; what `read` returns, in what order, and
every exception (`EndOfStream`, a damaged file's `RecordingError` or `FrameError`) are exactly the wrapped source's,
each raised at the position where the source raised it. After an exception the worker reads on only when the caller
asks for the next frame, so a caller that stops at the first error leaves the source exactly where it stopped.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from typing import Any

from runtime.errors import FrameTimeout
from runtime.frames.frame import Frame
from runtime.sources.idle_priority import run_at_idle_priority
from runtime.sources.source import FrameSource

log = logging.getLogger(__name__)


class ReadAhead(FrameSource):
    """Wraps a recording source; up to `depth` frames are decoded ahead. Attributes are the wrapped source's.

    `prepare(frame)`, when given, runs on the worker after each read: it attaches model inputs to `frame.prepared`
    (`Perception.prepare`). If it raises, the frame is delivered unprepared and the loop's thread meets the same
    error where it would have without read-ahead."""

    def __init__(self, source: FrameSource, depth: int = 2,
                 prepare: Callable[[Frame], Any] | None = None) -> None:
        if depth < 1:
            raise ValueError(f"read-ahead depth must be >= 1, got {depth}")
        self.source = source
        self.prepare = prepare
        self.name = f"{getattr(source, 'name', 'source')} (read-ahead)"
        self._queue: queue.Queue[tuple[Frame | None, BaseException | None]] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="frames:read-ahead", daemon=True)
        self._resume = threading.Event()  # set by `read` once it has handed an exception to the caller
        self._thread.start()

    def _put(self, item: tuple[Frame | None, BaseException | None]) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _prepared(self, frame: Frame) -> Frame:
        if self.prepare is not None:
            try:
                self.prepare(frame)
            except Exception as exc:  # the loop's thread redoes it and raises it in its place
                log.debug("%s: frame %d left unprepared (%s: %s)", self.name, frame.index, type(exc).__name__, exc)
        return frame

    def _run(self) -> None:
        run_at_idle_priority()
        while not self._stop.is_set():
            try:
                item: tuple[Frame | None, BaseException | None] = (self._prepared(self.source.read()), None)
            except BaseException as exc:  # every error is the caller's to see, in order, where it happened
                item = (None, exc)
            if not self._put(item):
                return
            if item[1] is not None:  # hold until the caller has seen the error and asks for more
                while not self._resume.wait(0.1):
                    if self._stop.is_set():
                        return
                self._resume.clear()

    def read(self, timeout_s: float = 1.0) -> Frame:
        """The next frame of the recording (or the exception the recording raised at this position)."""
        try:
            frame, error = self._queue.get(timeout=timeout_s)
        except queue.Empty:
            raise FrameTimeout(f"{self.name}: no frame decoded within {timeout_s:.2f} s") from None
        if error is not None:
            self._resume.set()
            raise error
        return frame  # type: ignore[return-value]

    def close(self) -> None:
        """Stop the worker and close the wrapped source. Safe to call twice."""
        self._stop.set()
        self._thread.join(timeout=0.5)  # a file read takes milliseconds; a blocked one ends when the source closes
        self.source.close()
        self._thread.join(timeout=1.0)
        if self._thread.is_alive():
            log.warning("%s: the read-ahead worker did not stop within 1.5 s of close", self.name)

    def __getattr__(self, name: str) -> Any:
        if name == "source":  # not set yet (a failed __init__): no recursion
            raise AttributeError(name)
        return getattr(self.source, name)
