"""Poses: joining an odometry history or a pose file to camera frames (interpolated at each stamp, never
extrapolated), and the integer-nanosecond stamps every file uses. Names resolve on first use (PEP 562), so this
package and `runtime.sources` can import each other's modules without a cycle."""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {"PoseJoin": "poses", "PoseSource": "poses"}
__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f"runtime.poses.{_WHERE[name]}"), name)
    try:
        return importlib.import_module(f"runtime.poses.{name}")
    except ModuleNotFoundError:
        raise AttributeError(f"module 'runtime.poses' has no attribute {name!r}") from None
