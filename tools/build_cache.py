"""One machine-local cache of exported builds for tests and benchmarks: `build/test-cache/<preset>-<quant>`.

A cached build is reused while it still verifies against its manifest and was exported by the same export code
(a fingerprint of `export/`, `models/` and `formats/` kept beside it), and exported again otherwise: a fresh clone
builds each preset once, a tampered or half-written entry is never used, and a cache left by older export code cannot
hide what a fresh clone would see.
"""

from __future__ import annotations

import fcntl
import hashlib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CACHE_DIR = REPO / "build" / "test-cache"
EXPORT_CODE_DIRS = ("export", "models", "formats")
FINGERPRINT_NAME = ".export-code.sha256"


def export_code_fingerprint(repo: Path = REPO) -> str:
    """sha256 over the paths and bytes of every Python file the export runs (not the runtime, which only reads)."""
    digest = hashlib.sha256()
    for folder in EXPORT_CODE_DIRS:
        for path in sorted((repo / folder).rglob("*.py")):
            digest.update(path.relative_to(repo).as_posix().encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _fingerprint_path(out: Path) -> Path:
    return out.parent / f"{out.name}{FINGERPRINT_NAME}"


@contextmanager
def _locked(out: Path) -> Iterator[None]:
    """One process at a time per cache entry (the suite and the robot-install check may ask for it together):
    the second waits for the first's export and then reuses it."""
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.parent / f".{out.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def stamp_matches(preset: str, quant: str = "fp32", cache_dir: Path = CACHE_DIR) -> bool:
    """Whether the cached `preset`/`quant` entry was exported by the current export code (its stamp alone, in
    milliseconds: `cached_build` still verifies the files before use)."""
    stamp = _fingerprint_path(Path(cache_dir) / f"{preset}-{quant}")
    return stamp.exists() and stamp.read_text().strip() == export_code_fingerprint()


def cached_build(preset: str, quant: str = "fp32", cache_dir: Path = CACHE_DIR) -> Path:
    """Path of a verified `preset`/`quant` build, exporting it on first use or when the export code changed."""
    out = Path(cache_dir) / f"{preset}-{quant}"
    with _locked(out):
        return _cached_build_locked(preset, quant, out)


def _cached_build_locked(preset: str, quant: str, out: Path) -> Path:
    from runtime.artifacts.manifest import BuildError, load_build

    fingerprint = export_code_fingerprint()
    stamp = _fingerprint_path(out)
    if out.exists() and stamp.exists() and stamp.read_text().strip() == fingerprint:
        try:
            load_build(out)
            return out
        except BuildError:
            pass
    from export.pipeline import export_build  # only to export: a verified cache needs no torch

    stamp.unlink(missing_ok=True)
    export_build(preset=preset, quant=quant, out=out, force=True)
    stamp.write_text(fingerprint + "\n")
    return out


def main(argv: list[str] | None = None) -> int:
    """`python -m tools.build_cache PRESET [QUANT]`: print the cached build's path, exporting it when needed."""
    import argparse

    ap = argparse.ArgumentParser(description="print the path of a verified cached build, exporting it when needed")
    ap.add_argument("preset")
    ap.add_argument("quant", nargs="?", default="fp32")
    args = ap.parse_args(argv)
    print(cached_build(args.preset, args.quant))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
