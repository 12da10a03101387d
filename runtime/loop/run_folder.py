"""The run folder every `dynam3d run` / `profile` / `demo` writes: recording, profile, trace, chart, memory, summary.

Field runs become replayable fixtures: `recording.mcap` holds the frames, poses, token counts, actions, motion results
and base status of the run. Files are written atomically (temporary file, fsync, rename) so a killed run never
leaves a half-written summary that looks complete.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path


def atomic_write_bytes(path: Path, data: bytes) -> Path:
    """Write `data` to `path` through a temporary file in the same folder, fsync it, then rename over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path


def atomic_write_json(path: Path, obj: object) -> Path:
    """JSON flavour of `atomic_write_bytes` (indented, keys in insertion order)."""
    return atomic_write_bytes(path, (json.dumps(obj, indent=2, default=_jsonable) + "\n").encode())


def _jsonable(obj: object) -> object:
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if hasattr(obj, "__dict__"):
        return vars(obj)
    return str(obj)


class RunFolder:
    """`runs/<UTC time>-<name>/` with fixed file names, so tools and people find the same things in every run."""

    def __init__(self, root: Path | str = "runs", name: str = "run") -> None:
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        base = Path(root) / f"{stamp}-{name}"
        path, n = base, 1
        while path.exists():
            n += 1
            path = base.with_name(f"{base.name}-{n}")
        path.mkdir(parents=True)
        self.path = path

    @property
    def recording(self) -> Path:
        return self.path / "recording.mcap"

    @property
    def profile_json(self) -> Path:
        return self.path / "profile.json"

    @property
    def trace_json(self) -> Path:
        return self.path / "trace.json"

    @property
    def chart_png(self) -> Path:
        return self.path / "stages.png"

    @property
    def memory(self) -> Path:
        return self.path / "memory.d3m"

    @property
    def summary_json(self) -> Path:
        return self.path / "summary.json"
