"""The .d3m file: a whole memory, versioned, checksummed and written atomically.

Layout: magic `D3MEMORY` (8 bytes) | format version (u32 LE) | header length (u32 LE) | header (UTF-8 JSON:
fingerprint, summary, array table) | payload (the arrays' raw bytes, C order, back to back) | SHA-256 of everything
before it (32 bytes). No pickle anywhere. Writing goes through `runtime.atomic_io` (temporary file in the same
folder, fsync, rename): a crash or a full disk never leaves a half-written map under the final name, and the
previous map stays intact.
"""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path

import numpy as np

from runtime.atomic_io import atomic_write
from runtime.errors import Dynam3DError

MAGIC = b"D3MEMORY"
FORMAT_VERSION = 1
_PREFIX = struct.Struct("<8sII")


class MemoryFileError(Dynam3DError):
    """A .d3m file is missing, damaged, of another format version, or made for another build/profile."""


def write_d3m(path: Path, header: dict, arrays: dict[str, np.ndarray]) -> Path:
    """Write `arrays` with `header` to `path` atomically (tmp file, fsync, rename)."""
    table = []
    offset = 0
    blobs = []
    for name, arr in arrays.items():
        a = np.ascontiguousarray(arr)
        if a.dtype.hasobject:
            raise TypeError(f"array {name} has object dtype; .d3m stores plain numbers only")
        table.append({"name": name, "dtype": a.dtype.str, "shape": list(a.shape), "offset": offset, "nbytes": a.nbytes})
        blobs.append(a)
        offset += a.nbytes
    head = dict(header, format="dynam3d-memory", version=FORMAT_VERSION, arrays=table, payload_bytes=offset)
    head_bytes = json.dumps(head, sort_keys=True).encode()
    prefix = _PREFIX.pack(MAGIC, FORMAT_VERSION, len(head_bytes))

    def write(f) -> None:
        digest = hashlib.sha256()
        for chunk in (prefix, head_bytes):
            f.write(chunk)
            digest.update(chunk)
        for a in blobs:
            mv = memoryview(a).cast("B") if a.nbytes else b""
            f.write(mv)
            digest.update(mv)
        f.write(digest.digest())

    size = len(prefix) + len(head_bytes) + offset + 32
    return atomic_write(Path(path), write, size_hint=size)


def read_header(path: Path) -> dict:
    """The header of a .d3m file (fingerprint, summary) after checking magic and version; no checksum pass."""
    path = Path(path)
    if not path.is_file():
        raise MemoryFileError(f"{path}: no such memory file")
    with open(path, "rb") as f:
        prefix = f.read(_PREFIX.size)
        magic, version, n = _check_prefix(path, prefix)
        head = f.read(n)
    if len(head) != n:
        raise MemoryFileError(f"{path}: truncated (header cut short); the file is damaged")
    return _parse_header(path, head)


def read_d3m(path: Path) -> tuple[dict, dict[str, np.ndarray]]:
    """Read and verify a .d3m file: magic, version, size, checksum. Returns (header, arrays)."""
    path = Path(path)
    if not path.is_file():
        raise MemoryFileError(f"{path}: no such memory file")
    data = path.read_bytes()
    _, _, n = _check_prefix(path, data[: _PREFIX.size])
    if len(data) < _PREFIX.size + n + 32:
        raise MemoryFileError(f"{path}: truncated ({len(data)} bytes); the file is damaged")
    body, stored = data[:-32], data[-32:]
    if hashlib.sha256(body).digest() != stored:
        raise MemoryFileError(f"{path}: checksum mismatch (truncated or corrupted); the file is damaged")
    header = _parse_header(path, data[_PREFIX.size : _PREFIX.size + n])
    payload = memoryview(body)[_PREFIX.size + n :]
    if len(payload) != header.get("payload_bytes"):
        raise MemoryFileError(f"{path}: payload size does not match its header; the file is damaged")
    arrays = {}
    try:
        for entry in header["arrays"]:
            a = np.frombuffer(payload, dtype=np.dtype(entry["dtype"]), count=int(np.prod(entry["shape"])),
                              offset=entry["offset"])
            arrays[entry["name"]] = a.reshape(entry["shape"]).copy()
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise MemoryFileError(f"{path}: bad array table ({exc}); the file is damaged") from None
    return header, arrays


def _check_prefix(path: Path, prefix: bytes) -> tuple[bytes, int, int]:
    if len(prefix) < _PREFIX.size:
        raise MemoryFileError(f"{path}: truncated ({len(prefix)} bytes); not a complete .d3m memory file")
    magic, version, n = _PREFIX.unpack(prefix)
    if magic != MAGIC:
        raise MemoryFileError(f"{path}: not a dynam3d memory file (bad magic {magic!r})")
    if version != FORMAT_VERSION:
        raise MemoryFileError(
            f"{path}: memory format version {version}, this runtime reads version {FORMAT_VERSION}; "
            "rebuild the map with `dynam3d explore`"
        )
    return magic, version, n


def _parse_header(path: Path, head: bytes) -> dict:
    try:
        header = json.loads(head.decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise MemoryFileError(f"{path}: unreadable header; the file is damaged") from None
    if not isinstance(header, dict) or header.get("format") != "dynam3d-memory":
        raise MemoryFileError(f"{path}: header does not describe a dynam3d memory")
    return header
