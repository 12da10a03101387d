"""Helpers shared by the benchmarks (one definition of how a latency is measured)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np


def p50_ms(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of `fn()` in ms over `repeats` timed calls, after one untimed warm-up call."""
    fn()  # warm
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1e3)


def cpu_snapshot() -> tuple[float, float, float]:
    """(machine busy CPU-seconds, this process's CPU-seconds, wall time) to estimate other processes' load."""
    try:
        fields = [float(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
        busy = (sum(fields) - fields[3] - fields[4]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        busy = float("nan")
    t = os.times()
    return busy, t.user + t.system, time.time()


def others_share(start: tuple[float, float, float]) -> float:
    """Share of all CPUs that other processes used since `start` (0 = idle machine apart from this benchmark)."""
    busy, own, wall = cpu_snapshot()
    return max(0.0, ((busy - start[0]) - (own - start[1])) / max(1e-9, (wall - start[2]) * (os.cpu_count() or 1)))
