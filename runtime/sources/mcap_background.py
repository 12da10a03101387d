"""`BackgroundMcapWriter`: a run's recording written on its own thread, so a step does not wait for the disk.

A step's writes (the frame's images, its records, the ROS views) cost the control thread a few ms of CDR encoding,
zstd chunk compression and file I/O, on every step, on the robot's hot path. Here the control thread only hands
each write over: a bounded queue between it and one writer thread that calls the `McapWriter` in the order the
writes were made, as the ROS views' cloud and the viewer already are (`runtime/loop/viz_worker.py`). JSON records are
encoded on the caller's thread (a record may change after the call); frames are handed over as they are (a frame is
never written again once read). A full queue (the disk fell behind) drops the write and counts it per topic: the
loop never waits for the disk; the counts are logged at `close()` and written into the recording itself
(`/dynam3d/recorder`), so a recording with gaps says so.

A write that fails on the thread (disk full, a frame the format cannot hold) stops the recording there: the error is
raised by the next write of the control thread, or by `close()` if none came, never lost; `close()` finishes the file
with what was written before it.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from typing import Any

from runtime.errors import Dynam3DError, RecordingError
from runtime.frames.frame import Frame
from runtime.sources.mcap_recording import McapWriter, _json_default

log = logging.getLogger(__name__)
RECORDER_TOPIC = "/dynam3d/recorder"  # written at close when writes were dropped: {"dropped": {topic: n}}
FRAME_ITEM = "frame"  # the drop count's key for a whole frame
_END = object()


class BackgroundMcapWriter:
    """`McapWriter`'s write methods, made on a writer thread fed by a bounded queue; `close()` drains and finishes."""

    def __init__(self, writer: McapWriter, capacity: int = 64, close_timeout_s: float = 30.0) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.writer = writer
        self.path = writer.path
        self.T_base_cam = writer.T_base_cam  # the ROS views read the mount from the writer
        self.close_timeout_s = close_timeout_s
        self.dropped: dict[str, int] = {}
        self.written = 0
        self.write_cpu_s = 0.0  # the writer thread's CPU time: what recording costs, off the control thread
        self.error: BaseException | None = None
        self._reported = False
        self._closed = False
        self._queue: queue.Queue = queue.Queue(maxsize=capacity)
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    @property
    def count(self) -> int:
        """Frames written so far (on the thread)."""
        return self.writer.count

    # --- the control thread's side ------------------------------------------------------------------------------
    def write_frame(self, frame: Frame) -> None:
        """Queue one frame (colour, depth, camera info, poses, mask)."""
        self._submit(FRAME_ITEM, self.writer.write_frame, (frame,))

    def write_json(self, topic: str, stamp_s: float, record: dict) -> None:
        """Queue a JSON object on `topic` at `stamp_s`, encoded now."""
        self._check()
        data = json.dumps(record, default=_json_default).encode()
        self._submit(topic, self.writer.write_json, (topic, stamp_s, data))

    def write_cdr(self, topic: str, schema_name: str, schema_text: str, stamp_ns: int, data: bytes) -> None:
        """Queue a CDR-encoded ROS 2 message (`McapWriter.write_cdr`)."""
        self._submit(topic, self.writer.write_cdr, (topic, schema_name, schema_text, stamp_ns, data))

    def _submit(self, what: str, method: Any, args: tuple) -> None:
        self._check()
        try:
            self._queue.put_nowait((what, method, args))
        except queue.Full:
            self.dropped[what] = self.dropped.get(what, 0) + 1
            if sum(self.dropped.values()) == 1:
                log.warning("%s: the recorder fell behind the loop; writes are dropped (counted, written at close)",
                            self.path)

    def _check(self) -> None:
        """Raise the writer thread's error (once it failed, every later write raises it)."""
        if self._closed:
            raise RecordingError(f"{self.path}: writer is closed")
        if self.error is not None:
            self._reported = True
            self._raise()

    def _raise(self) -> None:
        exc = self.error
        if isinstance(exc, Dynam3DError):  # already says what is wrong and what to do (a frame the format can't hold)
            raise exc
        raise RecordingError(
            f"{self.path}: writing the recording failed ({type(exc).__name__}: {exc}); it holds what was written "
            "before: free disk space or choose another runs folder (--no-record runs without one)") from exc

    # --- the writer thread --------------------------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _END:
                return
            if self.error is not None:
                continue  # the recording stopped at the error: nothing after it is written
            _what, method, args = item
            t0 = time.thread_time()
            try:
                method(*args)
                self.written += 1
            except BaseException as exc:  # noqa: BLE001 - kept for the control thread, raised at its next write
                self.error = exc
                log.error("%s: a recording write failed (%s: %s); the recording stops here", self.path,
                          type(exc).__name__, exc)
            finally:
                self.write_cpu_s += time.thread_time() - t0

    def close(self) -> None:
        """Write what is queued, then finish the file; raises the thread's error if no write raised it yet. Safe to
        call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._queue.put(_END, timeout=self.close_timeout_s)
            self._thread.join(self.close_timeout_s)
        except queue.Full:
            log.error("%s: the recorder did not drain in %.0f s; the rest is lost", self.path, self.close_timeout_s)
        if self._thread.is_alive():  # still writing: finishing the file now would race it
            self.writer.abort()
            raise RecordingError(f"{self.path}: the recorder did not finish its writes in {self.close_timeout_s:.0f}"
                                 " s (a stalled disk?); the file holds what was written, without its index")
        if self.dropped and self.error is None:
            log.warning("%s: %d recording writes dropped (the recorder fell behind): %s", self.path,
                        sum(self.dropped.values()), self.dropped)
            self.writer.write_json(RECORDER_TOPIC, 0.0, {"dropped": dict(self.dropped)})
        try:
            self.writer.close()
        except Exception:
            self.writer.abort()
            if self.error is None:
                raise
        if self.error is not None and not self._reported:
            self._reported = True
            self._raise()

    def abort(self) -> None:
        """Stop without finishing the file (after a failure elsewhere); what was written stays readable."""
        self._closed = True
        try:
            self._queue.put_nowait(_END)
        except queue.Full:
            pass
        self.writer.abort()

    def __enter__(self) -> BackgroundMcapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
