"""The soak's two update windows measured in the same seconds (bench/soak.py, module docstring there).

After the soak, a fresh `Memory` (the lived one's networks, compat profile and config, warmed up the same way)
replays the soak's first window (frames 0..W-1, the same fixture frames, lap drift and stamps) while the lived memory
goes on for W more frames (N..N+W-1, continuing its laps and stamps), interleaved frame by frame with the one that goes
first alternating (as bench/memory.py `run_interleaved`). A drift of the VM's speed then falls on both windows alike.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable

import numpy as np

from bench.common import cpu_snapshot, others_share

# (frame, patch features, segments) of soak frame k at stamp s
FrameMaker = Callable[[int, float], tuple]


def timed_update(memory, frame, feats, segs) -> tuple[float, dict[str, float]]:
    """One `memory.update`: its wall time (ms) and its per-stage times (`UpdateStats.stage_ms`)."""
    t0 = time.perf_counter()
    stats = memory.update(frame, feats, segs)
    return (time.perf_counter() - t0) * 1e3, dict(stats.stage_ms)


def stats_ms(ms: list[float]) -> dict[str, float]:
    a = np.asarray(ms)
    return {"p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)), "p99": float(np.percentile(a, 99))}


def stage_breakdown(stages: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """p50 and p99 of each stage over a window's updates (a stage a frame did not run counts 0 ms), so a slower
    window can be told by stage."""
    names = sorted({k for s in stages for k in s})
    out = {}
    for name in names:
        a = np.asarray([s.get(name, 0.0) for s in stages])
        out[name] = {"p50": round(float(np.percentile(a, 50)), 3), "p99": round(float(np.percentile(a, 99)), 3)}
    return out


def ratio_p99(first: dict, last: dict) -> dict[str, float]:
    return {"first_1k": round(first["p99"], 2), "last_1k": round(last["p99"], 2),
            "ratio": round(last["p99"] / first["p99"], 3)}


def state(memory) -> dict:
    """What the replay must reproduce: the counts, and digests of the live points' positions and the live
    instances' positions and features (the encoder's outputs)."""
    store, inst = memory.store, memory.instances
    live = np.flatnonzero(store.alive[: store.high_water])
    rows = np.flatnonzero(inst.alive)
    return {"points": int(store.n_alive), "instances": len(inst), "zones": len(memory.zones),
            "points_sha1": hashlib.sha1(store.positions[live].tobytes()).hexdigest()[:16],
            "instances_sha1": hashlib.sha1(inst.positions[rows].tobytes() + inst.features[rows].tobytes())
            .hexdigest()[:16]}


def paired_windows(lived, make_memory: Callable[[], object], make_frame: FrameMaker, stamps: list[float],
                   window: int, first_state: dict[str, int]) -> dict:
    """Replay frames 0..w-1 (w = min(window, frames fed)) in a fresh memory from `make_memory` beside frames
    N..N+w-1 of `lived`, interleaved, and time both. `stamps` are the stamps the soak fed; `first_state` is
    `state(lived)` after its frame w-1, which the replay must reproduce (`replay_check`)."""
    fresh = make_memory()
    done = len(stamps)
    w = min(window, done)
    times: dict[str, list[float]] = {"first": [], "last": []}
    stages: dict[str, list[dict]] = {"first": [], "last": []}
    stamp = stamps[-1]
    start = cpu_snapshot()
    t_start = time.perf_counter()
    for i in range(w):
        stamp += 0.1
        jobs = [("first", fresh, make_frame(i, stamps[i])), ("last", lived, make_frame(done + i, stamp))]
        for key, memory, (frame, feats, segs) in (jobs if i % 2 == 0 else jobs[::-1]):
            ms, st = timed_update(memory, frame, feats, segs)
            times[key].append(ms)
            stages[key].append(st)
    first, last = stats_ms(times["first"]), stats_ms(times["last"])
    replayed = state(fresh)
    return {
        "p99": ratio_p99(first, last),
        "first_1k": first,
        "last_1k": last,
        "stage_ms": {"first_1k": stage_breakdown(stages["first"]), "last_1k": stage_breakdown(stages["last"])},
        "frames": {"first_1k": [0, w - 1], "last_1k": [done, done + w - 1]},
        "replay_check": {"soak_after_first_window": first_state, "replay": replayed,
                         "same_state": replayed == first_state},
        "wall_s": round(time.perf_counter() - t_start, 1),
        "others_cpu_share": round(others_share(start), 3),
    }
