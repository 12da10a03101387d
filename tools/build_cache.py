"""One machine-local cache of exported builds for tests and benchmarks: `build/test-cache/<preset>-<quant>`.

A cached build is reused while it still verifies against its manifest, and exported again otherwise, so a fresh
clone builds each preset once and a tampered or half-written cache entry can never be used.
"""

from __future__ import annotations

from pathlib import Path

CACHE_DIR = Path(__file__).resolve().parents[1] / "build" / "test-cache"


def cached_build(preset: str, quant: str = "fp32", cache_dir: Path = CACHE_DIR) -> Path:
    """Path of a verified `preset`/`quant` build, exporting it on first use."""
    from runtime.artifacts.manifest import BuildError, load_build

    out = Path(cache_dir) / f"{preset}-{quant}"
    if out.exists():
        try:
            load_build(out)
            return out
        except BuildError:
            pass
    from export.pipeline import export_build  # only to export: a verified cache needs no torch

    export_build(preset=preset, quant=quant, out=out, force=True)
    return out
