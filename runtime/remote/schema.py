"""The robot <-> server message envelope: magic, schema version, kind, a JSON header and named binary blobs.

Layout (little endian): `b"D3MR"`, u16 schema version, u8 kind, u32 header length, the UTF-8 JSON header, then the
blobs back to back (their names and lengths are in the header's `blobs` list). The version is read before anything
else, so a peer of another version is told so in one line ("server speaks schema 2, this robot 1") instead of
failing on a field it does not know. Bump `SCHEMA_VERSION` whenever a header field or a blob changes meaning.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field

from runtime.errors import Dynam3DError

SCHEMA_VERSION = 1
MAGIC = b"D3MR"
_PREFIX = struct.Struct("<4sHBI")

# message kinds
HELLO, WELCOME, FRAME, DECISION, REFUSED = 1, 2, 3, 4, 5
KIND_NAMES = {HELLO: "hello", WELCOME: "welcome", FRAME: "frame", DECISION: "decision", REFUSED: "refused"}


class RemoteError(Dynam3DError):
    """The robot/server exchange failed in a way the user must fix (wrong id, refused, no server)."""


class SchemaMismatch(RemoteError):
    """The peer speaks another schema version (or is not a dynam3d peer at all)."""

    def __init__(self, message: str, theirs: int | None) -> None:
        super().__init__(message)
        self.theirs = theirs


@dataclass
class Message:
    """A decoded envelope: kind, JSON header, named blobs, and the size it had on the wire."""

    kind: int
    header: dict
    blobs: dict[str, bytes] = field(default_factory=dict)
    version: int = SCHEMA_VERSION
    nbytes: int = 0

    @property
    def kind_name(self) -> str:
        return KIND_NAMES.get(self.kind, f"kind {self.kind}")


def pack(kind: int, header: dict, blobs: dict[str, bytes] | None = None, version: int = SCHEMA_VERSION) -> bytes:
    """One envelope as bytes; `version` other than the current one only for tests of the mismatch path."""
    blobs = blobs or {}
    head = dict(header)
    head["blobs"] = [[name, len(data)] for name, data in blobs.items()]
    text = json.dumps(head, separators=(",", ":")).encode()
    return b"".join([_PREFIX.pack(MAGIC, version, kind, len(text)), text, *blobs.values()])


def unpack(data: bytes | memoryview, me: str, peer: str, version: int = SCHEMA_VERSION) -> Message:
    """Decode an envelope; raises `SchemaMismatch` naming both sides' versions, `RemoteError` when it is damaged.

    `me`/`peer` are the words used in the message ("robot", "server")."""
    view = memoryview(data)
    if len(view) < _PREFIX.size or bytes(view[:4]) != MAGIC:
        raise SchemaMismatch(f"the {peer} sent a message that is not a dynam3d remote message (no {MAGIC!r} "
                             f"prefix); check that --remote/--listen points at a dynam3d peer", None)
    _, theirs, kind, head_len = _PREFIX.unpack_from(view)
    if theirs != version:
        raise SchemaMismatch(f"the {peer} speaks remote schema {theirs}, this {me} {version}; install the same "
                             f"dynam3d-edge version on the robot and the workstation", theirs)
    end = _PREFIX.size + head_len
    try:
        header = json.loads(bytes(view[_PREFIX.size:end]))
        blobs: dict[str, bytes] = {}
        for name, n in header.pop("blobs", []):
            blobs[name] = bytes(view[end:end + n])
            if len(blobs[name]) != n:
                raise ValueError(f"blob {name!r} is cut short")
            end += n
    except (ValueError, TypeError) as exc:
        raise RemoteError(f"damaged message from the {peer} ({exc})") from None
    return Message(kind, header, blobs, theirs, len(view))
