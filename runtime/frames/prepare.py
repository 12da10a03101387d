"""Chaining the per-frame `prepare` steps a reader thread runs ahead of the loop (CLIP input, memory geometry)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from runtime.frames.frame import Frame


def chain_prepares(*steps: Callable[[Frame], Any] | None) -> Callable[[Frame], Frame] | None:
    """One `prepare(frame)` that runs `steps` in order (None entries dropped); None when there are none.

    A step that raises stops the chain: the frame keeps what the earlier steps attached, and the loop makes the
    rest itself (every consumer of `frame.prepared` falls back to computing its input)."""
    chosen = [s for s in steps if s is not None]
    if not chosen:
        return None

    def prepare(frame: Frame) -> Frame:
        for step in chosen:
            step(frame)
        return frame

    return prepare
