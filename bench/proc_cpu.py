"""Per-process CPU for bench-offload: which cores a process may run on, its CPU time from /proc (all threads), and
pinning the robot and the server to different cores so the overhead measured is the split's, not contention's."""

from __future__ import annotations

import os
import re
from pathlib import Path


def cores_of(pid: int) -> list[int]:
    """The cores every thread of `pid` may run on now (their union), as the kernel has them."""
    seen: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            seen |= os.sched_getaffinity(int(task.name))
        except (ProcessLookupError, PermissionError):
            pass
    return sorted(seen)


def cpu_ns(pid: int) -> float:
    """CPU nanoseconds of the live threads of process `pid` so far (/proc schedstat: ns, where stat counts 10 ms
    ticks, too coarse for one step)."""
    total = 0.0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            total += int((task / "schedstat").read_text().split()[0])
        except (FileNotFoundError, ProcessLookupError, IndexError):
            pass
    return total


def split_cores() -> tuple[set[int], set[int]] | None:
    """(robot cores, server cores): the two processes on different cores where the machine has two or more, so the
    overhead measured is the split's, not the two processes competing for one core; None on one core."""
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        return None
    half = len(cores) // 2
    return set(cores[:half]), set(cores[half:])


def pin(pid: int, cores: set[int] | None) -> None:
    """Put every thread of process `pid` on `cores` (threads started later inherit it from theirs)."""
    if cores is None:
        return
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            os.sched_setaffinity(int(task.name), cores)
        except (ProcessLookupError, PermissionError):
            pass


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process `pid` so far (all its threads)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


TRANSPORT_THREAD = re.compile(r"^(net|rx|tx|app|acc)-\d+$|^Watchdog")  # Zenoh's runtime threads (Rust, named)


def cpu_ns_by_thread_group(pid: int) -> dict[str, float]:
    """CPU ns so far of process `pid`'s live threads in three groups: `control` (the main thread: the loop's
    control thread), `transport` (Zenoh's named runtime threads) and `other` (Python's other threads: the frame
    reader, which decodes and encodes frames, the recorder's ROS views)."""
    out = {"control": 0.0, "transport": 0.0, "other": 0.0}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            ns = int((task / "schedstat").read_text().split()[0])
            name = (task / "comm").read_text().strip()
        except (FileNotFoundError, ProcessLookupError, IndexError):
            continue
        group = "control" if task.name == str(pid) else "transport" if TRANSPORT_THREAD.match(name) else "other"
        out[group] += ns
    return out
