"""The run folder every `dynam3d run` / `profile` / `demo` writes: recording, profile, trace, chart, memory, summary.

Field runs become replayable fixtures: `recording.mcap` holds the frames, poses, token counts, actions, motion results
and base status of the run. Files are written atomically (temporary file, fsync, rename) so a killed run never
leaves a half-written summary that looks complete.
"""

from __future__ import annotations

import time
from pathlib import Path

from formats.files import atomic_write_bytes, atomic_write_json

__all__ = ["RunFolder", "atomic_write_bytes", "atomic_write_json"]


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
