"""Live view with rerun (`--viz`, `--viz connect`, `--viz web[:PORT]`): colour, depth and segments, the memory in 3D
(points by instance, instance boxes, zones), the top-down map and path, each decision, the gate's and the monitor's
decisions with their zones, and per-stage latency, in one layout (runtime/loop/viz_layout.py).

The recording always goes to `viz.rrd` in the run folder (open it with `rerun viz.rrd`); `--viz connect` also streams
to a rerun viewer already listening on the default port; `--viz web` serves rerun's web viewer and the stream for a
browser (runtime/loop/viz_web.py). The control thread only takes a step's snapshot (references to arrays the loop
never writes again); a thread keeps the newest one and, at most `--viz-hz` times a second (runtime/loop/viz_rate.py),
pickles it to a drawing process at lower priority that runs rerun (runtime/loop/viz_child.py): the rerun work shares
neither the robot's interpreter lock nor its priority, so the view never slows or stops the robot. rerun is an
optional extra (`pip install 'dynam3d-edge[viz]'`); without it `--viz` fails at start with that instruction, never
mid-episode.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import logging
import os
import pickle
import select
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from runtime.errors import ConfigError
from runtime.frames import Frame
from runtime.loop.viz_child import BUFFER_HEADER, FRAME_HEADER, open_rerun
from runtime.loop.viz_draw import MemoryView, SafetyZones, StepSnapshot, make_view
from runtime.loop.viz_rate import DEFAULT_MAX_HZ, RateCappedWorker

log = logging.getLogger(__name__)
__all__ = ["DEFAULT_MAX_HZ", "MemoryView", "RerunViz", "memory_view", "open_rerun"]
CHILD_START_TIMEOUT_S = 60.0  # python, numpy and rerun imported at low priority on a busy robot


def _memory_arrays(memory: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """What the view needs of a live memory, as arrays the next update cannot change (the control thread's part)."""
    points = memory.points_world()  # cached and replaced, never written, by the next update
    store = memory.store
    live = np.flatnonzero(store.alive[: store.high_water])  # the rows `points_world` returns, in its order
    ids = store.instance[live]  # a gather: a copy
    zones = np.asarray(memory.zones.positions[memory.zones.live_rows()], dtype=np.float32)
    return points, ids, zones, float(memory.config.zone_size_m)


def memory_view(memory: Any) -> MemoryView:
    """The points (world frame), their instance ids and colours, and a square per live zone of `memory`."""
    return make_view(*_memory_arrays(memory))


class _Path:
    """The camera's positions, appended on the control thread; `view()` is never written afterwards (a snapshot
    may hold it while the next steps append)."""

    def __init__(self) -> None:
        self._xyz = np.zeros((256, 3), np.float32)
        self.n = 0

    def append(self, xyz: np.ndarray) -> None:
        if self.n == len(self._xyz):
            self._xyz = np.concatenate([self._xyz, np.zeros_like(self._xyz)])  # a new buffer: old views stay valid
        self._xyz[self.n] = xyz
        self.n += 1

    def view(self) -> np.ndarray:
        return self._xyz[: self.n]


def _require_rerun() -> None:
    """Fail at start, in this process, when the [viz] extra is missing (rerun itself is imported by the child)."""
    if importlib.util.find_spec("rerun") is None:
        raise ConfigError("--viz needs rerun: pip install 'dynam3d-edge[viz]' (rerun-sdk)")


class RerunViz:
    """Takes a snapshot per step on the control thread; a thread hands the newest, at most `max_hz` a second, to the
    drawing process, which draws it on the `step` timeline."""

    def __init__(self, rrd_path: Path, connect: bool = False, web: Any = None, zones: SafetyZones | None = None,
                 max_hz: float = DEFAULT_MAX_HZ) -> None:
        _require_rerun()
        if not (max_hz > 0 and np.isfinite(max_hz)):
            raise ConfigError(f"--viz-hz must be a positive number of draws a second, got {max_hz}; e.g. --viz-hz 4")
        self.rrd_path = Path(rrd_path)
        self.viewer = None
        grpc = ["default"] if connect else []
        if web is not None:
            from runtime.loop.viz_web import WebViewer

            self.viewer = WebViewer(web)
            grpc.append(self.viewer.grpc_url)
        try:
            self.proc = self._start_child(grpc, zones)
        except BaseException:
            if self.viewer is not None:
                self.viewer.close()
            raise
        self._path = _Path()
        self._child_stats: dict | None = None
        self.worker = RateCappedWorker(self._send, max_hz=max_hz)
        self._closed = False
        if self.viewer is not None:
            print(f"viz: open {self.viewer.url} in a browser (rerun web viewer)", flush=True)

    def _start_child(self, grpc: list[str], zones: SafetyZones | None) -> subprocess.Popen:
        import runtime

        cmd = [sys.executable, "-m", "runtime.loop.viz_child", "--rrd", str(self.rrd_path)]
        for url in grpc:
            cmd += ["--grpc", url]
        if zones is not None:
            cmd += ["--zones", json.dumps(dataclasses.asdict(zones))]
        root = str(Path(runtime.__file__).resolve().parents[1])  # this tree's `runtime`, wherever the cwd is
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p))
        proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
                                start_new_session=True)  # a Ctrl-C is ours: the last step is still drawn
        ready, _, _ = select.select([proc.stdout], [], [], CHILD_START_TIMEOUT_S)
        line = proc.stdout.readline() if ready else b""
        if line.strip() != b"ready":
            proc.kill()
            proc.wait(5.0)
            raise ConfigError(f"the view's drawing process (rerun) did not start (exit {proc.returncode}); see its "
                              "message above, check rerun-sdk is installed (pip install 'dynam3d-edge[viz]')")
        return proc

    @property
    def url(self) -> str | None:
        return self.viewer.url if self.viewer is not None else None

    def log_step(self, index: int, frame: Frame, memory: Any, record: Any, segments: np.ndarray | None = None,
                 stage_ms: dict[str, float] | None = None) -> bool:
        """Hand one step to the view (it replaces a step not drawn yet). `record` is the loop's `StepRecord` or
        just the action's text. Only references and small copies: the frame's and the memory's arrays are never
        written again."""
        snap = StepSnapshot(index=index, action=record if isinstance(record, str) else record.action)
        if not isinstance(record, str):
            snap.action_text, snap.gate, snap.gate_decisions = record.action_text, record.gate, record.gate_decisions
            snap.motions, snap.safety = list(record.motions), list(record.safety)
        snap.rgb, snap.depth_m, snap.segments = frame.rgb, frame.depth_m, segments  # a frame is never written again
        snap.T_world_cam = None if frame.T_world_cam is None else np.array(frame.T_world_cam)
        snap.T_world_base = None if frame.T_world_base is None else np.array(frame.T_world_base)
        if snap.T_world_cam is not None:
            self._path.append(snap.T_world_cam[:3, 3])
        snap.path_xyz = self._path.view()
        snap.stage_ms = dict(stage_ms or {})
        if hasattr(memory, "points_world") and hasattr(memory, "store"):
            snap.memory = _memory_arrays(memory)
        return self.worker.submit(snap)

    def _send(self, snap: StepSnapshot) -> None:
        """The worker's draw: one pickle down the pipe, the arrays written from their own memory (the interpreter
        lock is free while the bytes go; the write waits for the child, never the loop)."""
        buffers: list[pickle.PickleBuffer] = []
        payload = pickle.dumps(snap, protocol=5, buffer_callback=buffers.append)
        try:
            out = self.proc.stdin
            out.write(FRAME_HEADER.pack(len(payload), len(buffers)))
            out.write(payload)
            for buf in buffers:
                raw = buf.raw()
                out.write(BUFFER_HEADER.pack(raw.nbytes))
                out.write(raw)
            out.flush()
        except (BrokenPipeError, ValueError, OSError):
            raise ConfigError(f"the view's drawing process has ended (exit {self.proc.poll()})") from None

    def stats(self) -> dict:
        """For the run summary: steps handed over, drawn, dropped (a newer one replaced them before their turn),
        failed; the drawing process's CPU per drawn step and this process's per handed-over step; the viewer's
        address."""
        out: dict = self.worker.stats()
        out["send_cpu_ms_mean"] = out.pop("draw_cpu_ms_mean")
        out["draw_cpu_ms_mean"] = None
        if self._child_stats is not None:
            out["logged"] = self._child_stats["logged"]
            out["failed"] += self._child_stats["failed"]
            out["draw_cpu_ms_mean"] = self._child_stats["draw_cpu_ms_mean"]
        if self.viewer is not None:
            out["url"] = self.viewer.url
        return out

    def stop_logging(self) -> None:
        """Draw the newest step, flush the file and the stream, end the drawing process; the web viewer (if any)
        keeps serving."""
        if self._closed:
            return
        self._closed = True
        self.worker.close()
        try:
            self.proc.stdin.write(FRAME_HEADER.pack(0, 0))
            self.proc.stdin.close()
        except (BrokenPipeError, ValueError, OSError):
            pass
        ready, _, _ = select.select([self.proc.stdout], [], [], 30.0)
        line = self.proc.stdout.readline() if ready else b""
        try:
            self._child_stats = json.loads(line)
        except ValueError:
            log.warning("viz: the drawing process did not report (exit %s); the view may miss its last steps",
                        self.proc.poll())
        try:
            self.proc.wait(10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5.0)
        if self.worker.dropped:
            log.info("viz: %d of %d steps were replaced by a newer one before their turn (the view draws at most "
                     "%.3g a second); the robot was not slowed", self.worker.dropped, self.worker.submitted,
                     1.0 / self.worker.min_interval_s)

    def hold(self, stop: Any) -> None:
        """Keep the web view up after the episode until a signal (Ctrl-C) sets `stop`."""
        if self.viewer is None:
            return
        print(f"viz: the view stays up at {self.viewer.url}; Ctrl-C to end", flush=True)
        stop.event.wait()

    def close(self) -> None:
        self.stop_logging()
        if self.viewer is not None:
            self.viewer.close()
