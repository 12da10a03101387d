"""Records each written artifact for the manifest: stamps its ONNX metadata, reads its signature back from the file,
hashes it and its external-data files, and reports progress (one call per artifact)."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from pathlib import Path

from export.onnx_io import external_files, set_metadata, signature
from export.torch_models import Models
from formats import sha256_file as sha_file

REPO = Path(__file__).resolve().parents[1]
Progress = Callable[[str, dict], None]


def git_revision() -> str:
    """Short git revision of this checkout ("unknown" outside git)."""
    try:
        return subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class ArtifactWriter:
    """Collects the manifest entries (`artifacts`) of one build as the stages write them."""

    def __init__(self, models: Models, base_meta: dict, progress: Progress) -> None:
        self.m, self.base_meta, self.progress = models, base_meta, progress
        self.artifacts: dict[str, dict] = {}

    def finish(self, name: str, path: Path, source_key: str, parity: dict, t0: float,
               extra_meta: dict | None = None) -> None:
        """An ONNX artifact: metadata into the file, then its manifest entry (signature, hashes, size, parity)."""
        m = self.m
        meta = {**self.base_meta, "dynam3d.artifact": name, "dynam3d.source": m.source.get(source_key, source_key),
                "dynam3d.source_sha256": m.source_sha.get(source_key, ""), **(extra_meta or {})}
        set_metadata(path, meta)
        sig = signature(path)
        entry = {"path": path.name, "sha256": sha_file(path), **sig, "metadata": meta, "parity": parity,
                 "size_bytes": path.stat().st_size}
        ext = external_files(path)
        if ext:
            entry["external_data"] = [{"path": e.name, "sha256": sha_file(e)} for e in ext]
            entry["size_bytes"] += sum(e.stat().st_size for e in ext)
        self.add(name, entry, t0, parity)

    def add(self, name: str, entry: dict, t0: float, parity: dict | None = None) -> None:
        """Any artifact's ready manifest entry; reports progress."""
        self.artifacts[name] = entry
        self.progress(name, {"seconds": round(time.time() - t0, 1), "size_bytes": entry["size_bytes"],
                             "parity": entry["parity"] if parity is None else parity})
