"""`dynam3d memory view map.d3m`: a saved memory in the same view as a run's `--viz web` (points by instance,
instance boxes with ids, zones on the floor, the path, the top-down map); `--rrd out.rrd` writes it instead."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from runtime.errors import Dynam3DError


def memory_snapshot(path: Path) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, float], np.ndarray]:
    """(points world, instance ids, zone positions, zone size) and the trajectory of a .d3m file."""
    from runtime.memory.evaluation import memory_points_world
    from runtime.memory.persist import MemoryFileError, read_d3m

    header, arrays = read_d3m(path)
    try:
        live, points, _ = memory_points_world(arrays)
        ids = arrays["store.instance"][live].astype(np.int64)
        zones = arrays["zones.positions"][arrays["zones.alive"].astype(bool)].astype(np.float32)
        path_xyz = np.asarray(arrays["memory.trajectory"], np.float32).reshape(-1, 3)
    except (KeyError, IndexError, ValueError) as exc:
        raise MemoryFileError(f"{path}: memory arrays are inconsistent ({exc}); the file is damaged") from None
    zone_m = float(header.get("fingerprint", {}).get("config", {}).get("zone_size_m", 2.0))
    return (points.astype(np.float32), ids, zones, zone_m), path_xyz


def view(args: argparse.Namespace) -> dict:
    """Log the memory once (static), then serve it until Ctrl-C, or write it to `--rrd`."""
    from runtime.atomic_io import check_file_target
    from runtime.loop.shutdown import StopRequest
    from runtime.loop.viz import RerunViz
    from runtime.loop.viz_draw import StepSnapshot
    from runtime.loop.viz_web import WebSpec

    if args.png is not None:
        raise Dynam3DError("memory view writes no PNG; use `dynam3d memory inspect MAP --png OUT.png`")
    if args.rrd is not None:
        check_file_target(args.rrd, "rerun file")
    memory, path_xyz = memory_snapshot(args.path)
    web = None if args.rrd is not None else WebSpec(web_port=args.port, bind=args.viz_bind)
    rrd = args.rrd if args.rrd is not None else Path(args.path).with_suffix(".viz.rrd")
    viz = RerunViz(rrd, web=web)
    try:
        T = np.eye(4)
        if len(path_xyz):
            T[:3, 3] = path_xyz[-1]
        viz.worker.submit(StepSnapshot(index=0, action=f"saved memory {Path(args.path).name}", T_world_cam=T,
                                       path_xyz=path_xyz if len(path_xyz) else T[None, :3, 3], memory=memory))
        viz.stop_logging()
        summary = {"file": str(args.path), "points": int(len(memory[0])), "instances": int(len(np.unique(
            memory[1][memory[1] >= 0]))), "zones": int(len(memory[2]))}
        if web is None:
            return {**summary, "rrd": str(rrd)}
        stop = StopRequest()
        with stop:
            viz.hold(stop)
        return {**summary, "url": viz.url}
    finally:
        viz.close()
