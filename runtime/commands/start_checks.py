"""What `run`, `profile` and `demo` can refuse from the command line alone, before any model loads or folder is made
(imported before the loop, whose imports need onnxruntime)."""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

from runtime.errors import ConfigError


def _installed(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


def check_before_start(args: argparse.Namespace) -> None:
    """onnxruntime present (unless the models run on a `--remote` server); a RealSense recording given its poses."""
    if not getattr(args, "remote", None) and not _installed("onnxruntime"):
        raise ConfigError("onnxruntime is not installed, and the models run in it: install the runtime's extra, "
                          "`pip install '.[cpu]'` (or `'.[gpu]'` on a CUDA machine; `dynam3d-edge[cpu]` from a wheel)")
    from runtime.sources.open import is_recording_spec

    source = str(getattr(args, "source", ""))
    if is_recording_spec(source) and Path(source).suffix.lower() in (".bag", ".db3") and args.poses is None:
        raise ConfigError(f"{source}: a RealSense recording has no poses; give them with --poses FILE (a TUM "
                          f"trajectory, or an odometry MCAP with --poses-frame base)")
