"""`BackgroundReader`: a thread that keeps the newest frame of a blocking producer, for live cameras.

`read(timeout_s)` returns only a frame newer than the last one returned and raises `FrameTimeout` otherwise (never a
stale frame). When the producer raises or delivers nothing for `reconnect_after_s`, `reconnect()` is called and the
thread keeps going: a camera that stops sending never kills the loop, and frames flow again once it is back.

With `prepare`, a second thread at idle CPU priority runs `prepare(frame)` on the newest frame (it attaches model
inputs to `frame.prepared`, `Perception.prepare`), so the step that reads the frame finds them made. It never delays
a frame: `read` returns the newest frame whether or not it is prepared yet, and frames that arrive while one is being
prepared are skipped by the preparer, not queued.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from runtime.errors import FrameTimeout
from runtime.frames.frame import Frame
from runtime.sources.idle_priority import run_at_idle_priority

log = logging.getLogger(__name__)


class BackgroundReader:
    """Runs `grab(timeout_s) -> Frame | None` in a daemon thread; `reconnect()` after failures or silence."""

    def __init__(
        self,
        name: str,
        grab: Callable[[float], Frame | None],
        reconnect: Callable[[], None] | None = None,
        reconnect_after_s: float = 2.0,
        poll_s: float = 0.1,
        prepare: Callable[[Frame], object] | None = None,
    ) -> None:
        self.name = name
        self._grab = grab
        self._reconnect = reconnect
        self.reconnect_after_s = reconnect_after_s
        self.poll_s = poll_s
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._seq = 0
        self._returned = 0
        self.reconnects = 0
        self.last_error: str | None = None
        self._stop = threading.Event()
        self.prepare = prepare
        self._thread = threading.Thread(target=self._run, name=f"frames:{name}", daemon=True)
        self._thread.start()
        self.prepare_errors = 0
        self._preparer: threading.Thread | None = None
        if prepare is not None:
            self._preparer = threading.Thread(target=self._prepare_newest, name=f"frames:{name}:prepare", daemon=True)
            self._preparer.start()

    def _prepare_newest(self) -> None:
        run_at_idle_priority()
        done = 0
        while not self._stop.is_set():
            with self._cond:
                if self._seq == done:
                    self._cond.wait(self.poll_s)
                    continue
                frame, done = self._latest, self._seq
            try:
                self.prepare(frame)  # type: ignore[misc]
            except Exception as exc:  # the loop's thread redoes it and raises it in its place
                self.prepare_errors += 1
                log.debug("%s: frame left unprepared (%s: %s)", self.name, type(exc).__name__, exc)

    def _run(self) -> None:
        last_frame_t = time.monotonic()
        while not self._stop.is_set():
            try:
                frame = self._grab(self.poll_s)
            except Exception as exc:  # a device error must not end the thread: log, reconnect, go on
                self.last_error = f"{type(exc).__name__}: {exc}"
                log.warning("%s: %s", self.name, self.last_error)
                frame = None
                time.sleep(self.poll_s)
            now = time.monotonic()
            if frame is not None:
                last_frame_t = now
                with self._cond:
                    self._latest = frame
                    self._seq += 1
                    self._cond.notify_all()
            elif now - last_frame_t > self.reconnect_after_s and self._reconnect is not None:
                log.warning("%s: no frame for %.1f s, reconnecting", self.name, now - last_frame_t)
                try:
                    self._reconnect()
                    self.reconnects += 1
                except Exception as exc:
                    self.last_error = f"reconnect failed: {type(exc).__name__}: {exc}"
                    log.warning("%s: %s", self.name, self.last_error)
                last_frame_t = time.monotonic()

    def read(self, timeout_s: float = 1.0) -> Frame:
        """The newest frame not yet returned; `FrameTimeout` naming the stream when none arrives in time."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._seq == self._returned:
                left = deadline - time.monotonic()
                if left <= 0:
                    hint = f" (last error: {self.last_error})" if self.last_error else ""
                    raise FrameTimeout(
                        f"{self.name}: no new frame within {timeout_s:.2f} s{hint}; check the cable and that no "
                        "other process holds the camera (the reader keeps trying to reconnect)"
                    )
                self._cond.wait(left)
            self._returned = self._seq
            assert self._latest is not None
            return self._latest

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self._preparer is not None:
            self._preparer.join(timeout=2.0)
