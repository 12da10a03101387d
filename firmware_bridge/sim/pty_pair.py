"""The pty pair behind every simulated serial device (the Kobuki firmware, the SLCAN adapter, the sim's RPLidar): the
device owns the master end, the host opens the slave's path with its real serial code."""

from __future__ import annotations

import fcntl
import os
import tty


def open_raw_pty() -> tuple[int, int, str]:
    """(master_fd, slave_fd, slave_path): raw on both ends, or the line discipline rewrites \\r and binary bytes; the
    master non-blocking, as the device's loop polls it with select and must never hang in a read or a write."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    fcntl.fcntl(master, fcntl.F_SETFL, fcntl.fcntl(master, fcntl.F_GETFL) | os.O_NONBLOCK)
    return master, slave, os.ttyname(slave)


def close_fds(*fds: int | None) -> None:
    """Close each open fd of a pair; one already closed (or None) is skipped."""
    for fd in fds:
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass
