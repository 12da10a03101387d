"""Import pybullet quietly: its C module prints a build-time banner when imported, which clutters CLI output."""

from __future__ import annotations

import ctypes
import os
import sys
from types import ModuleType


def _flush_c_stdio() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


def load_pybullet() -> ModuleType:
    """Return the pybullet module, importing it with fds 1 and 2 on /dev/null so its banner is dropped.

    Raises ImportError with the install hint when the `[sim]` extra is missing.
    """
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stdout.flush()
    sys.stderr.flush()
    saved: dict[int, int] = {}
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        for fd in (1, 2):
            saved[fd] = os.dup(fd)
            os.dup2(devnull, fd)
        os.close(devnull)
    except OSError:  # no real fds (embedded interpreter): accept the banner
        pass
    try:
        import pybullet
    except ImportError as exc:
        raise ImportError(
            "the simulated world needs pybullet: install the sim extra (pip install 'dynam3d-edge[sim]')"
        ) from exc
    finally:
        _flush_c_stdio()
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
    return pybullet
