"""Build folders: the manifest loader that refuses a build whose files do not match (and, later, ORT sessions)."""

from runtime.artifacts.manifest import Build, BuildError, load_build

__all__ = ["Build", "BuildError", "load_build"]
