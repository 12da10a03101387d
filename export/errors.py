"""The export room's own user-facing error (export may not import runtime)."""

from __future__ import annotations


class ExportError(Exception):
    """An export cannot proceed: bad arguments, an existing output folder, a failed graph or parity check."""

    user_facing = True
