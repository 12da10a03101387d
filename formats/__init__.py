"""What the export stage and the runtime must agree on, in one place both may import (standard library only).

`export/` may not import `runtime/` and the runtime may not import `export/` (see the import rules), so the build
manifest's format version, the file checksum, the atomic writer and the project version live here once instead of
being copied on both sides with a "must say the same" comment.
"""

from formats.files import atomic_write_bytes, atomic_write_json, atomic_writer, sha256_file
from formats.manifest import MANIFEST_FORMAT_VERSION, OLD_MANIFEST_FORMATS
from formats.version import project_version

__all__ = ["MANIFEST_FORMAT_VERSION", "OLD_MANIFEST_FORMATS", "atomic_write_bytes", "atomic_write_json",
           "atomic_writer", "project_version", "sha256_file"]
