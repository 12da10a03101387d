"""The `FrameSource` contract every camera, recording and simulator implements (modelled on lerobot's `Camera`)."""

from __future__ import annotations

import abc
from collections.abc import Iterator

from runtime.errors import EndOfStream
from runtime.frames.frame import Frame


class FrameSource(abc.ABC):
    """A source of `Frame`s. `read` blocks up to `timeout_s` and raises `FrameTimeout` rather than repeat a stale frame.

    Recordings raise `EndOfStream` after their last frame; iterating a source yields frames until then.
    """

    name: str = "source"
    # True for file readers that decode in `read` and whose only state is their position (TUM, MCAP): the loop may
    # decode their next frames ahead on a worker thread (`ReadAhead`)
    decodes_in_read: bool = False

    @abc.abstractmethod
    def read(self, timeout_s: float = 1.0) -> Frame:
        """Return the next fresh frame, or raise `FrameTimeout` / `EndOfStream`."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the device or file. Safe to call twice."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __iter__(self) -> Iterator[Frame]:
        while True:
            try:
                yield self.read()
            except EndOfStream:
                return
