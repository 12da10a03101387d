"""The project's version, read from the installed package's metadata (pyproject.toml is the only place it is set)."""

from __future__ import annotations

from importlib import metadata

DISTRIBUTION = "dynam3d-edge"


def project_version() -> str:
    """`dynam3d-edge`'s installed version, or "0+unknown" when run from a tree that was never installed."""
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return "0+unknown"
