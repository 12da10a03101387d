"""`tomllib` on Python 3.11+, its `tomli` backport on 3.10 (the robots' Ubuntu 22.04 and JetPack 6 ship 3.10)."""

import sys

if sys.version_info >= (3, 11):  # noqa: UP036 - the robot install runs on 3.10 too
    import tomllib  # novermin
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

__all__ = ["tomllib"]
