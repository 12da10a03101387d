"""bench-loop's `viz_web` row: the same loop without and with `--viz web` (a stream client connected), and the
time `log_step` takes on the control thread."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.loop import bench_build


class _TimedViz:
    """A `RerunViz` whose `log_step` (all the loop itself does for the view) is timed on the control thread."""

    def __init__(self, viz: Any) -> None:
        self.viz, self.log_step_ms = viz, []

    def log_step(self, *args: Any, **kwargs: Any) -> bool:
        t0 = time.perf_counter()
        ok = self.viz.log_step(*args, **kwargs)
        self.log_step_ms.append((time.perf_counter() - t0) * 1e3)
        return ok


def _process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a running process (its threads, not its children), from /proc."""
    import os

    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# A p95 of 20 steps is their 19th value: one preempted step decides it. The tiny build's steps take ~50 ms, so its
# row times every frame of the fixture on each side (39 after the warm-up, seconds of bench time); the demo's 1 s
# steps keep the bench's count.
ROW_STEPS_AT_LEAST = {"tiny": 39}


def bench_viz_web(preset: str, steps: int) -> dict:
    """The `--viz web` row: the plain loop without and with the web view (served on a free loopback port, its stream
    read by a connected client as a browser's viewer would), in one run. Goal: step overhead p95 within 3 ms of the
    plain step's (`viz_overhead_p95_delta_ms`); `log_step_ms_*` is the loop's own cost of the view per step. The view
    draws at its default rate (`viz_max_hz`): `viz.dropped` counts the steps a newer one replaced before their turn,
    `viz.send_cpu_ms_mean` the robot process's CPU per drawn step (the pickle to the drawing process)."""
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
    without = bench_build(preset, steps, "plain")
    with tempfile.TemporaryDirectory() as tmp:
        viz = RerunViz(Path(tmp) / "viz.rrd", web=WebSpec(web_port=free_port()))
        # the client stands in for the browser, which runs on the engineer's laptop, not on the robot: here it
        # shares the robot's two cores, so it runs at the lowest priority, as the viewer's server does
        client = subprocess.Popen([str(rerun_executable()), viz.viewer.grpc_url, "--save", str(Path(tmp) / "seen.rrd"),
                                   "--bind", "127.0.0.1", "--port", str(free_port())], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, env=dict(os.environ, RERUN_APP_ONLY="true"),
                                  preexec_fn=lambda: os.nice(19))
        timed = _TimedViz(viz)
        pids = {"client": client.pid, "viewer": viz.viewer.proc.pid, "drawing": viz.proc.pid}
        cpu0 = {k: _process_cpu_s(p) for k, p in pids.items()}
        try:
            with_viz = bench_build(preset, steps, "plain", viz=timed)
            cpu1 = {k: _process_cpu_s(p) for k, p in pids.items()}
        finally:
            viz.close()
            client.terminate()
            client.wait(10)
    log_ms = np.asarray(timed.log_step_ms[1:])
    return {
        "steps": with_viz["steps"],
        "step_ms_p50": with_viz["step_ms_p50"], "step_ms_p95": with_viz["step_ms_p95"],
        "plain_step_ms_p50": without["step_ms_p50"], "plain_step_ms_p95": without["step_ms_p95"],
        "overhead_ms_p50": with_viz["overhead_ms_p50"], "overhead_ms_p95": with_viz["overhead_ms_p95"],
        "plain_overhead_ms_p50": without["overhead_ms_p50"], "plain_overhead_ms_p95": without["overhead_ms_p95"],
        "viz_overhead_p95_delta_ms": with_viz["overhead_ms_p95"] - without["overhead_ms_p95"],
        "log_step_ms_p50": float(np.percentile(log_ms, 50)), "log_step_ms_p95": float(np.percentile(log_ms, 95)),
        "viz": viz.stats(), "viz_max_hz": DEFAULT_MAX_HZ, "goal_p95_delta_ms": 3.0,
        # CPU of the processes beside the loop, per step: the stream client stands in for a browser (on a laptop,
        # not the robot, in use; nice 19 here), the viewer is rerun's server (idle priority), drawing is rerun itself
        # (nice 10)
        "beside_cpu_ms_per_step": {k: round((cpu1[k] - cpu0[k]) * 1e3 / (with_viz["steps"] + 1), 2) for k in pids},
    }
