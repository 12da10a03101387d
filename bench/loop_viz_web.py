"""bench-loop's `viz_web` row: the loop's steps with and without `--viz web` (a stream client connected), paired in
alternating blocks of the same runs, and the time `log_step` takes on the control thread."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.loop import bench_build


class _BlockedViz:
    """A `RerunViz` the loop hands every step to, which passes on (and times, on the control thread) only the steps
    of every other block of `block` steps: the others run with the view's processes up but given nothing. `phase`
    1 swaps the blocks, so two runs give every fixture frame once with the view and once without."""

    def __init__(self, viz: Any, block: int, phase: int) -> None:
        self.viz, self.block, self.phase = viz, block, phase
        self.log_step_ms: list[float] = []
        self.on: list[bool] = []  # per step handed over, in order: whether it went to the view

    def is_on(self, index: int) -> bool:
        return index == 0 or ((index - 1) // self.block + self.phase) % 2 == 0  # the warm-up step draws in both

    def log_step(self, index: int, *args: Any, **kwargs: Any) -> bool:
        on = self.is_on(index)
        self.on.append(on)
        if not on:
            return True
        t0 = time.perf_counter()
        ok = self.viz.log_step(index, *args, **kwargs)
        self.log_step_ms.append((time.perf_counter() - t0) * 1e3)
        return ok


def _elsewhere() -> None:
    """In the stand-in browser's process before it starts: otherwise idle CPU only (Linux SCHED_IDLE), nice 19 where
    that is refused."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        os.nice(19)


def _process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a running process (its threads, not its children), from /proc."""
    import os

    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# A p95 of 20 steps is their 19th value: one preempted step decides it. The tiny build's steps take ~50 ms, so its
# runs step through every frame of the fixture (39 after the warm-up, seconds of bench time); the demo's 1 s steps
# keep the bench's count.
ROW_STEPS_AT_LEAST = {"tiny": 39}
# steps per block of the paired row: the view draws at most DEFAULT_MAX_HZ (4), so a block of the tiny build's ~50 ms
# steps holds ~2 drawn steps; every demo step (~1 s) is drawn
BLOCK_STEPS = {"tiny": 8}
DEFAULT_BLOCK_STEPS = 4
# runs of the paired row, the blocks swapped from one to the next: a p95 over the ~34 steps per side of two runs is
# their second largest, which one preempted step decides (the same code gave -1.0, +2.0 and +9.7 ms in three runs)
RUNS = {"tiny": 4}
DEFAULT_RUNS = 2


def bench_viz_web(preset: str, steps: int) -> dict:
    """The `--viz web` row: the plain loop with the web view up (served on a free loopback port, its stream read by a
    connected client as a browser's viewer would), the steps handed to it in alternating blocks (`_BlockedViz`), in
    runs with the blocks swapped from one to the next, so the steps with the view and those without share the same
    seconds and the same fixture frames. The first step of every block is left out on both sides (it carries the
    drawing of the block before, or lacks it). Goal: step overhead p95 with the view within 3 ms of the steps
    without (`viz_overhead_p95_delta_ms`); `log_step_ms_*` is the loop's own cost of the view per step. The view
    draws at its default rate (`viz_max_hz`): `viz.dropped` counts the steps a newer one replaced before their turn,
    `viz.send_cpu_ms_mean` the robot process's CPU per drawn step (the pickle to the drawing process).

    Why paired: this VM's throughput moves by 1.5-2x between phases seconds apart, and the two loops used to run one
    after the other, so the delta of two p95s over 39 steps each moved with the phase between them (-0.04, 4.98,
    1.56 and 5.64 ms in four idle runs of bench-loop, tiny build)."""
    import os
    import socket
    import subprocess
    import tempfile

    from runtime.loop.viz import DEFAULT_MAX_HZ, RerunViz
    from runtime.loop.viz_web import WebSpec, rerun_executable

    def free_port() -> int:
        while True:
            with socket.socket() as a, socket.socket() as b:
                a.bind(("127.0.0.1", 0))
                port = a.getsockname()[1]
                try:
                    b.bind(("127.0.0.1", port + 1))
                except OSError:
                    continue
                return port

    steps = max(steps, ROW_STEPS_AT_LEAST.get(preset, 0))
    block = BLOCK_STEPS.get(preset, DEFAULT_BLOCK_STEPS)
    sides: dict[str, list[float]] = {"on": [], "off": []}
    log_ms: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        viz = RerunViz(Path(tmp) / "viz.rrd", web=WebSpec(web_port=free_port()))
        # the client stands in for the browser, which runs on the engineer's laptop, not on the robot: here it
        # shares the robot's two cores, so it runs on otherwise idle CPU only (SCHED_IDLE, every thread it starts
        # inherits it), as the viewer's server does
        client = subprocess.Popen([str(rerun_executable()), viz.viewer.grpc_url, "--save", str(Path(tmp) / "seen.rrd"),
                                   "--bind", "127.0.0.1", "--port", str(free_port())], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, env=dict(os.environ, RERUN_APP_ONLY="true"),
                                  preexec_fn=_elsewhere)
        pids = {"client": client.pid, "viewer": viz.viewer.proc.pid, "drawing": viz.proc.pid}
        cpu0 = {k: _process_cpu_s(p) for k, p in pids.items()}
        drawn_steps = 0
        try:
            for run in range(RUNS.get(preset, DEFAULT_RUNS)):
                timed = _BlockedViz(viz, block, run % 2)
                r = bench_build(preset, steps, "plain", viz=timed, keep_steps=True)
                for i, (overhead, on) in enumerate(zip(r["overhead_ms_each"], timed.on[1:])):
                    if i % block:  # row i is step i + 1; a block's first step is left out
                        sides["on" if on else "off"].append(overhead)
                log_ms += timed.log_step_ms[1:]
                drawn_steps += len(timed.log_step_ms)
            cpu1 = {k: _process_cpu_s(p) for k, p in pids.items()}
        finally:
            viz.close()
            client.terminate()
            client.wait(10)
    on, off = np.asarray(sides["on"]), np.asarray(sides["off"])
    logs = np.asarray(log_ms)
    return {
        "steps": steps, "runs": RUNS.get(preset, DEFAULT_RUNS), "block_steps": block, "timed_steps_with": int(on.size),
        "timed_steps_without": int(off.size),
        "overhead_ms_p50": float(np.percentile(on, 50)), "overhead_ms_p95": float(np.percentile(on, 95)),
        "plain_overhead_ms_p50": float(np.percentile(off, 50)), "plain_overhead_ms_p95": float(np.percentile(off, 95)),
        "viz_overhead_p95_delta_ms": float(np.percentile(on, 95) - np.percentile(off, 95)),
        "viz_overhead_p50_delta_ms": float(np.percentile(on, 50) - np.percentile(off, 50)),
        "log_step_ms_p50": float(np.percentile(logs, 50)), "log_step_ms_p95": float(np.percentile(logs, 95)),
        "viz": viz.stats(), "viz_max_hz": DEFAULT_MAX_HZ, "goal_p95_delta_ms": 3.0,
        # CPU of the processes beside the loop, per step handed to the view: the stream client stands in for a
        # browser (on a laptop, not the robot, in use; nice 19 here), the viewer is rerun's server (idle priority),
        # drawing is rerun itself (nice 10)
        "beside_cpu_ms_per_step": {k: round((cpu1[k] - cpu0[k]) * 1e3 / max(1, drawn_steps), 2) for k in pids},
    }
