"""The runtime's atomic saves (.d3m maps, calibration.json): `formats.files.atomic_writer` plus what a user needs.

A file is written to `.NAME.tmp-PID` in the same folder, fsynced and renamed over NAME, so the previous file stays
intact until the new one is complete. Any failure (a full disk, a file too large, a read-only folder) removes the
temporary file and raises `StorageError` naming the file, the bytes it needed and the space that was free.
Temporary files left by a killed process (its PID no longer alive) are removed on the next save of that file.
"""

from __future__ import annotations

import errno
import logging
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from formats.files import atomic_writer
from runtime.errors import StorageError

log = logging.getLogger(__name__)


def temp_path(path: Path) -> Path:
    """The temporary name this process writes `path` under (the name formats.files.atomic_writer uses)."""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, owned by someone else
        return True
    return True


def remove_stale_temps(path: Path) -> list[Path]:
    """Remove `.NAME.tmp-PID` files next to `path` whose process is gone; returns what was removed."""
    removed = []
    for tmp in path.parent.glob(f".{path.name}.tmp-*"):
        pid_text = tmp.name.rsplit("-", 1)[-1]
        if not pid_text.isdigit() or int(pid_text) == os.getpid() or _pid_alive(int(pid_text)):
            continue
        try:
            tmp.unlink()
            removed.append(tmp)
            log.warning("%s: removed a temporary file left by a killed save (process %s)", tmp, pid_text)
        except OSError:
            pass
    return removed


def check_file_target(path: Path, what: str = "file") -> Path:
    """Refuse a folder where a file is to be written, or a parent path that is a file."""
    path = Path(path)
    if path.is_dir():
        raise StorageError(f"{path}: is a folder; give a {what} path (e.g. {path / ('out' + (path.suffix or ''))})")
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise StorageError(f"{path}: {parent} is a file, not a folder; choose a path inside a folder")
            break
    return path


def atomic_write(path: Path, write: Callable[[BinaryIO], None], size_hint: int | None = None) -> Path:
    """Write `path` atomically with `write(file)` (formats.files.atomic_writer); `StorageError` naming the file on
    any OS failure, after removing the temporary files of killed saves."""
    path = check_file_target(Path(path))
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temps(path)
        with atomic_writer(path) as f:
            write(f)
    except OSError as exc:
        raise _storage_error(path, exc, size_hint) from exc
    return path


def write_bytes_atomic(path: Path, data: bytes) -> Path:
    """Write bytes atomically (see `atomic_write`)."""
    return atomic_write(path, lambda f: f.write(data), size_hint=len(data))


def write_text_atomic(path: Path, text: str) -> Path:
    """Write UTF-8 text atomically (see `atomic_write`)."""
    return write_bytes_atomic(path, text.encode())


def _storage_error(path: Path, exc: OSError, size_hint: int | None) -> StorageError:
    need = f"; it needed {size_hint / 1e6:.1f} MB" if size_hint else ""
    try:
        free = f", {shutil.disk_usage(path.parent if path.parent.exists() else Path.cwd()).free / 1e6:.1f} MB free"
    except OSError:
        free = ""
    fix = {errno.ENOSPC: "free space or save to another disk", errno.EDQUOT: "free space or save elsewhere",
           errno.EFBIG: "the filesystem cannot hold a file this large: save to another disk",
           errno.EROFS: "the filesystem is read-only: save elsewhere",
           errno.EACCES: "no permission: choose a folder you can write"}.get(exc.errno or 0, "choose another path")
    return StorageError(f"{path}: could not save ({exc.strerror or exc}){need}{free}; the previous file is "
                        f"unchanged, no temporary file is left: {fix}")
