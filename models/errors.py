"""The models room's own user-facing error (models may not import runtime)."""

from __future__ import annotations


class ModelError(Exception):
    """A checkpoint or model folder cannot be loaded: wrong shapes, missing keys, unsupported architecture."""

    user_facing = True
