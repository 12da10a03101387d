"""The view's drawing process: rerun runs here, not in the robot's interpreter.

`RerunViz` (runtime/loop/viz.py) starts `python -m runtime.loop.viz_child` and writes each step's snapshot to its
stdin as a length-prefixed pickle (protocol 5, the arrays' bytes out of band, written from their own memory; a zero
length ends it). This process builds the rerun archetypes (the Python
conversions of points, colours, boxes, images), encodes them and writes the file and the stream: none of that
holds the robot's interpreter lock or runs at the robot's priority (it lowers its own, before any thread starts).
It says `ready` on stdout once its sinks are open, and, at the end, one JSON line of what it drew.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import pickle
import struct
import sys
import time
from pathlib import Path
from typing import Any, BinaryIO

from runtime.errors import ConfigError

log = logging.getLogger("runtime.loop.viz")
FRAME_HEADER = struct.Struct("<QI")  # pickle length in bytes (0 ends the stream), number of out-of-band buffers
BUFFER_HEADER = struct.Struct("<Q")  # one out-of-band buffer's length, its bytes follow
NICE = 10  # below the loop's threads; still a share of a busy core, so the last step is drawn


def open_rerun() -> Any:
    try:
        import rerun as rr
    except ModuleNotFoundError:
        raise ConfigError("--viz needs rerun: pip install 'dynam3d-edge[viz]' (rerun-sdk)") from None
    return rr


class Drawer:
    """Draws `StepSnapshot`s on the `step` timeline; keeps the stage names seen so far (the latency series)."""

    def __init__(self, rr: Any, zones: Any = None) -> None:
        self.rr, self.zones = rr, zones
        self.stage_names: list[str] = []

    def draw(self, snap: Any) -> None:
        from runtime.loop import viz_draw as draw

        rr = self.rr
        rr.set_time("step", sequence=snap.index)
        draw.draw_camera(rr, snap)
        if snap.T_world_cam is not None:
            T = snap.T_world_cam
            rr.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        if snap.path_xyz is not None and len(snap.path_xyz):
            draw.draw_path(rr, snap.path_xyz)
        if snap.memory is not None:
            draw.draw_memory(rr, draw.make_view(*snap.memory))
        draw.draw_safety(rr, snap, self.zones)
        draw.draw_decision(rr, snap)
        draw.draw_latency(rr, snap.stage_ms, self.stage_names)


def _read_exact(stream: BinaryIO, n: int) -> bytes | None:
    """`n` bytes, or None at end of input (the robot's process is gone)."""
    chunks, left = [], n
    while left:
        chunk = stream.read(left)
        if not chunk:
            return None
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def serve(stream: BinaryIO, drawer: Drawer) -> dict[str, int | float]:
    """Draw every snapshot read from `stream` until a zero length (or its end); what was drawn, for the summary."""
    logged = failed = 0
    cpu_s = 0.0
    while (head := _read_exact(stream, FRAME_HEADER.size)) is not None:
        size, n_buffers = FRAME_HEADER.unpack(head)
        if size == 0:
            break
        payload = _read_exact(stream, size)
        buffers = []
        for _ in range(n_buffers):
            length = _read_exact(stream, BUFFER_HEADER.size)
            buffers.append(None if length is None else _read_exact(stream, BUFFER_HEADER.unpack(length)[0]))
        if payload is None or None in buffers:
            break
        t0 = time.thread_time()
        try:
            snap = pickle.loads(payload, buffers=buffers)  # noqa: S301 - written by our parent over a private pipe
            drawer.draw(snap)
            logged += 1
        except Exception as exc:  # a bad step is skipped, the view goes on
            failed += 1
            if failed == 1:
                log.warning("viz: drawing a step failed (%s: %s); the run goes on", type(exc).__name__, exc)
        cpu_s += time.thread_time() - t0
    return {"logged": logged, "failed": failed, "draw_cpu_ms_mean": round(cpu_s * 1e3 / max(1, logged + failed), 3)}


def main(argv: list[str] | None = None) -> int:
    try:
        os.nice(NICE)  # first: every thread rerun starts inherits it
    except OSError:
        pass
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rrd", type=Path, required=True)
    parser.add_argument("--grpc", action="append", default=[], help="a stream sink: 'default' or a rerun+http URL")
    parser.add_argument("--zones", default=None, help="SafetyZones as JSON")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    rr = open_rerun()
    import rerun.blueprint as rrb

    from runtime.loop.viz_draw import SafetyZones
    from runtime.loop.viz_layout import blueprint

    rr.init("dynam3d", spawn=False)
    sinks = [rr.FileSink(str(args.rrd))]
    sinks += [rr.GrpcSink() if url == "default" else rr.GrpcSink(url) for url in args.grpc]
    rr.set_sinks(*sinks, default_blueprint=blueprint(rrb))
    zones = SafetyZones(**json.loads(args.zones)) if args.zones else None
    print("ready", flush=True)
    stats = serve(sys.stdin.buffer, Drawer(rr, zones))
    try:
        recording = rr.get_global_data_recording()
        if recording is not None:
            recording.flush(timeout_sec=10.0)
    finally:
        rr.disconnect()
    print(json.dumps(stats), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
