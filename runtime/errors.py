"""Project errors a user can cause: each names the thing at fault and the fix; the CLI prints them as one line."""

from __future__ import annotations


class Dynam3DError(Exception):
    """Root of the runtime's user-facing errors (bad file, missing model, no camera, wrong shape)."""

    user_facing = True  # the CLI prints these as one line and exits non-zero


class ConfigError(Dynam3DError):
    """A configuration value is invalid; the message says which field and what to set it to."""


class FrameError(Dynam3DError):
    """A frame could not be read or is unusable (truncated image, wrong size, no valid depth)."""


class FrameTimeout(FrameError):
    """No fresh frame arrived within the timeout; raised instead of returning a stale frame."""


class EndOfStream(FrameError):
    """A recording has no more frames. Not a fault: iteration over a source ends on it."""


class PoseError(Dynam3DError):
    """A frame's pose cannot be known (stamp outside the pose history, pose file shorter than the frames)."""


class RecordingError(Dynam3DError):
    """A recording file is missing, not of the expected format, or damaged."""


class UsageError(Dynam3DError):
    """The command line asks for something the command does not do (found after parsing); exit 2 like argparse's."""


class StorageError(Dynam3DError):
    """A file could not be written (disk full, file too large, read-only, a folder where a file belongs)."""


# Exit codes of every `dynam3d` command (documented in the README's "Exit codes" section).
EXIT_OK = 0  # done (also: a requested stop, SIGINT/SIGTERM, that shut down cleanly)
EXIT_ERROR = 1  # a user error or a failed check: one line naming the thing and the fix
EXIT_USAGE = 2  # the command line itself is wrong (unknown option, bad number): argparse's usage line
EXIT_BUG = 3  # an unexpected exception: a bug in dynam3d; the traceback is printed with where to report it
