"""Live view with rerun (`--viz`, `--viz connect`, `--viz web[:PORT]`): colour, depth and segments, the memory in 3D
(points by instance, instance boxes, zones), the top-down map and path, each decision, the gate's and the monitor's
decisions with their zones, and per-stage latency, in one layout (runtime/loop/viz_layout.py).

The recording always goes to `viz.rrd` in the run folder (open it with `rerun viz.rrd`); `--viz connect` also streams
to a rerun viewer already listening on the default port; `--viz web` serves rerun's web viewer and the stream for a
browser (runtime/loop/viz_web.py). The control thread only copies a step's snapshot into a bounded queue; a logging
thread draws it (runtime/loop/viz_worker.py), so the view never slows or stops the robot. rerun is an optional extra
(`pip install 'dynam3d-edge[viz]'`); without it `--viz` fails at start with that instruction, never mid-episode.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from runtime.errors import ConfigError
from runtime.frames import Frame
from runtime.loop import viz_draw as draw
from runtime.loop.viz_draw import MemoryView, SafetyZones, StepSnapshot, make_view
from runtime.loop.viz_worker import VizWorker

log = logging.getLogger(__name__)
__all__ = ["MemoryView", "RerunViz", "memory_view", "open_rerun"]


def open_rerun() -> Any:
    try:
        import rerun as rr
    except ModuleNotFoundError:
        raise ConfigError("--viz needs rerun: pip install 'dynam3d-edge[viz]' (rerun-sdk)") from None
    return rr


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


class RerunViz:
    """Takes a snapshot per step on the control thread; a logging thread draws it on the `step` timeline."""

    def __init__(self, rrd_path: Path, connect: bool = False, web: Any = None, zones: SafetyZones | None = None,
                 queue_capacity: int = 4) -> None:
        rr = self.rr = open_rerun()
        import rerun.blueprint as rrb

        from runtime.loop.viz_layout import blueprint

        self.rrd_path = Path(rrd_path)
        self.zones = zones
        self.viewer = None
        rr.init("dynam3d", spawn=False)
        sinks = [rr.FileSink(str(self.rrd_path))]
        if connect:
            sinks.append(rr.GrpcSink())
        if web is not None:
            from runtime.loop.viz_web import WebViewer

            self.viewer = WebViewer(web)
            sinks.append(rr.GrpcSink(self.viewer.grpc_url))
        rr.set_sinks(*sinks, default_blueprint=blueprint(rrb))
        self.path_xyz: list[np.ndarray] = []
        self.stage_names: list[str] = []
        self.worker = VizWorker(self._draw, capacity=queue_capacity)
        self._closed = False
        if self.viewer is not None:
            print(f"viz: open {self.viewer.url} in a browser (rerun web viewer)", flush=True)

    @property
    def url(self) -> str | None:
        return self.viewer.url if self.viewer is not None else None

    def log_step(self, index: int, frame: Frame, memory: Any, record: Any, segments: np.ndarray | None = None,
                 stage_ms: dict[str, float] | None = None) -> bool:
        """Hand one step to the logging thread (False: dropped, the queue was full). `record` is the loop's
        `StepRecord` or just the action's text. The memory is copied only when the thread is idle (the newest wins)."""
        snap = StepSnapshot(index=index, action=record if isinstance(record, str) else record.action)
        if not isinstance(record, str):
            snap.action_text, snap.gate, snap.gate_decisions = record.action_text, record.gate, record.gate_decisions
            snap.motions, snap.safety = list(record.motions), list(record.safety)
        snap.rgb, snap.depth_m, snap.segments = frame.rgb, frame.depth_m, segments  # a frame is never written again
        snap.T_world_cam = None if frame.T_world_cam is None else np.array(frame.T_world_cam)
        snap.T_world_base = None if frame.T_world_base is None else np.array(frame.T_world_base)
        snap.stage_ms = dict(stage_ms or {})
        if self.worker.idle() and hasattr(memory, "points_world") and hasattr(memory, "store"):
            snap.memory = _memory_arrays(memory)
        return self.worker.submit(snap)

    def _draw(self, snap: StepSnapshot) -> None:
        rr = self.rr
        rr.set_time("step", sequence=snap.index)
        draw.draw_camera(rr, snap)
        if snap.T_world_cam is not None:
            T = snap.T_world_cam
            rr.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            self.path_xyz.append(T[:3, 3].copy())
            draw.draw_path(rr, self.path_xyz)
        if snap.memory is not None:
            draw.draw_memory(rr, make_view(*snap.memory))
        draw.draw_safety(rr, snap, self.zones)
        draw.draw_decision(rr, snap)
        draw.draw_latency(rr, snap.stage_ms, self.stage_names)

    def stats(self) -> dict:
        """For the run summary: steps handed over, logged, dropped at a full queue, failed; the viewer's address."""
        out: dict = self.worker.stats()
        if self.viewer is not None:
            out["url"] = self.viewer.url
        return out

    def stop_logging(self) -> None:
        """Draw what is queued, flush the file and the stream; the web viewer (if any) keeps serving."""
        if self._closed:
            return
        self._closed = True
        self.worker.close()
        if self.worker.dropped:
            log.warning("viz: %d of %d steps were not drawn (the logging thread was behind); the robot was not "
                        "slowed", self.worker.dropped, self.worker.submitted)
        try:
            recording = self.rr.get_global_data_recording()
            if recording is not None:
                recording.flush(timeout_sec=10.0)
        finally:
            self.rr.disconnect()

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
