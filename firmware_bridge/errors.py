"""Errors of the firmware bridge. The CLI prints any of them as one line (`user_facing`), without a traceback."""

from __future__ import annotations


class BridgeError(Exception):
    """Root of every error the bridge raises on purpose: bad arguments, a missing link, a base that refuses."""

    user_facing = True


class BridgeConfigError(BridgeError, ValueError):
    """A base limits, backend name or argument is invalid; the message says what to change."""


class LinkError(BridgeError):
    """The wire to the base failed (CAN send error, ENOBUFS, bus-off, serial unplugged)."""


class ResetRefused(BridgeError):
    """`reset()` was asked while the cause of the latched stop is still present (e-stop pressed, RC in control)."""
