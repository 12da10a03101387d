"""Frame sources: the `FrameSource` contract and every implementation the runtime opens itself (live RealSense,
RealSense files, TUM folders, MCAP recordings), the plugin registry (the sim registers there) and the reader threads.

Names are resolved on first use (PEP 562), so importing one source module never imports the others: pose handling
(`runtime.poses`) and the sources import each other's modules without a cycle, and pyrealsense2 is imported only
when a RealSense source is opened.
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "FrameSource": "source", "McapRecording": "mcap_recording", "McapWriter": "mcap_recording",
    "RealSenseCamera": "realsense_camera", "RealSenseFile": "realsense_file", "TumFolder": "tum", "TumWriter": "tum",
    "open_recording": "open", "open_source": "open",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f"runtime.sources.{_WHERE[name]}"), name)
    try:
        return importlib.import_module(f"runtime.sources.{name}")
    except ModuleNotFoundError:
        raise AttributeError(f"module 'runtime.sources' has no attribute {name!r}") from None
