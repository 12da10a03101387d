"""`.npy` artifacts checked against their own header: a file cut short after export (then re-signed) would otherwise
pass the hash check and fail at `np.load(mmap_mode="r")` with numpy's "mmap length is greater than file size"."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from runtime.errors import Dynam3DError


class NpyArtifactError(Dynam3DError):
    """An `.npy` artifact whose header is unreadable or whose size does not match the header's shape."""


def check_npy(path: Path) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) of an `.npy` file whose byte count is exactly what its header says; else NpyArtifactError."""
    path = Path(path)
    redo = "re-export the build (or restore the file from the build that was exported)"
    try:
        with path.open("rb") as f:
            version = np.lib.format.read_magic(f)
            read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, _fortran, dtype = read(f)
            offset = f.tell()
    except (OSError, ValueError, SyntaxError, TypeError) as exc:
        raise NpyArtifactError(f"{path}: not a readable .npy array ({exc}); {redo}") from None
    if dtype.hasobject:
        raise NpyArtifactError(f"{path}: holds Python objects (dtype {dtype}), not numbers; {redo}")
    need = offset + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    have = path.stat().st_size
    if have != need:
        what = "is cut short" if have < need else "has trailing bytes"
        raise NpyArtifactError(
            f"{path}: {what}: {have} bytes, its header ({dtype} {list(shape)}) needs {need}; {redo}"
        )
    return tuple(shape), dtype


def load_npy(path: Path) -> np.ndarray:
    """The array of a checked `.npy` artifact, memory-mapped read-only."""
    check_npy(path)
    return np.load(path, mmap_mode="r", allow_pickle=False)
