"""What the logging thread draws of one step (a `StepSnapshot` taken on the control thread): colour, depth and the
segments; the memory in 3D (points by instance, an id'd box per instance, zones on the floor); the top-down map and
path; the decision; the gate's and the monitor's decisions with their zones; per-stage latency."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from runtime.memory.topdown import _colour as instance_colours  # the same colours as `dynam3d memory inspect --png`

ZONE_BOX_HALF_HEIGHT_M = 0.01  # zones are 2-D cells: drawn as flat squares on the floor
MAP_MAX_POINTS = 50_000  # the top-down map draws at most this many memory points (evenly strided)
ZONE_RGB = (0, 120, 200)
PATH_RGB = (255, 255, 255)
STOP_RGB, SLOW_RGB, IDLE_RGB = (255, 40, 40), (255, 190, 0), (110, 110, 110)
GATE_OK_RGB, GATE_CUT_RGB = (60, 200, 90), (255, 120, 0)


@dataclass(frozen=True)
class SafetyZones:
    """The body box and the collision monitor's zones ahead of the bumper, in the base frame (metres)."""

    front_m: float
    rear_m: float
    left_m: float
    right_m: float
    height_m: float
    stop_zone_m: float
    slow_zone_m: float

    @classmethod
    def of(cls, body: Any, stop_zone_m: float, slow_zone_m: float) -> SafetyZones:
        return cls(body.front_m, body.rear_m, body.left_m, body.right_m, body.height_m, stop_zone_m, slow_zone_m)


@dataclass
class MemoryView:
    """What the viewer draws of a memory: live points with their instance colours, and the live zones' cells."""

    points: np.ndarray  # [N,3] float32, world frame (as `Memory.points_world`)
    colours_rgb: np.ndarray  # [N,3] uint8, one colour per instance, grey for points in no instance
    instance_ids: np.ndarray  # [N] int, -1 for no instance
    zone_centres: np.ndarray  # [Z,3] float32, cell centres on the floor (z = 0)
    zone_half_sizes: np.ndarray  # [Z,3] float32


def make_view(points: np.ndarray, ids: np.ndarray, zone_positions: np.ndarray, zone_size_m: float) -> MemoryView:
    """Colours by instance and a flat square per zone cell."""
    centres = np.asarray(zone_positions, dtype=np.float32).reshape(-1, 3).copy()
    centres[:, 2] = 0.0
    half = np.tile(np.float32([zone_size_m / 2, zone_size_m / 2, ZONE_BOX_HALF_HEIGHT_M]), (len(centres), 1))
    ids = np.asarray(ids, dtype=np.int64)
    return MemoryView(np.asarray(points, np.float32), instance_colours(ids)[:, ::-1].copy(), ids, centres, half)


@dataclass
class StepSnapshot:
    """One step, copied on the control thread so the loop may go on while the logging thread draws it."""

    index: int
    action: str
    action_text: str = ""
    rgb: np.ndarray | None = None
    depth_m: np.ndarray | None = None
    segments: np.ndarray | None = None  # [g,g] patch labels
    T_world_cam: np.ndarray | None = None
    T_world_base: np.ndarray | None = None
    path_xyz: np.ndarray | None = None  # [n,3] the camera's positions so far, this step's last
    memory: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None  # points, ids, zone positions, zone size
    gate: str = ""
    gate_decisions: int = 0
    motions: list[dict] = field(default_factory=list)
    safety: list[dict] = field(default_factory=list)
    stage_ms: dict[str, float] = field(default_factory=dict)


def instance_boxes(view: MemoryView) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(ids, centres, half sizes, colours) of an axis-aligned box around each instance's points."""
    owned = view.instance_ids >= 0
    if not owned.any():
        empty = np.zeros((0, 3), np.float32)
        return np.zeros(0, np.int64), empty, empty, np.zeros((0, 3), np.uint8)
    ids, pts, cols = view.instance_ids[owned], view.points[owned], view.colours_rgb[owned]
    order = np.argsort(ids, kind="stable")
    ids, pts, cols = ids[order], pts[order], cols[order]
    uniq, starts = np.unique(ids, return_index=True)
    lo, hi = np.minimum.reduceat(pts, starts, axis=0), np.maximum.reduceat(pts, starts, axis=0)
    return uniq, (lo + hi) / 2, np.maximum((hi - lo) / 2, 0.02), cols[starts]


def draw_camera(rr: Any, snap: StepSnapshot) -> None:
    if snap.rgb is not None:
        rr.log("camera/image/rgb", rr.Image(snap.rgb))
        if snap.segments is not None and snap.segments.size:
            h, w = snap.rgb.shape[:2]
            g_rows, g_cols = snap.segments.shape
            rows = np.minimum(np.arange(h) * g_rows // h, g_rows - 1)
            cols = np.minimum(np.arange(w) * g_cols // w, g_cols - 1)
            rr.log("camera/image/segments", rr.SegmentationImage(snap.segments[rows][:, cols].astype(np.uint16),
                                                                 opacity=0.45))
    if snap.depth_m is not None:
        rr.log("camera/depth/image", rr.DepthImage(snap.depth_m, meter=1.0, colormap="turbo"))


def draw_memory(rr: Any, view: MemoryView) -> None:
    """The memory in 3D and on the top-down map (x forward/east, the map's y flipped so left is up)."""
    if len(view.points):
        rr.log("world/memory/points", rr.Points3D(view.points, colors=view.colours_rgb, radii=0.02))
    ids, centres, halves, colours = instance_boxes(view)
    rr.log("world/memory/instances", rr.Boxes3D(centers=centres, half_sizes=halves, colors=colours,
                                                labels=[f"#{i}" for i in ids], show_labels=True))
    rr.log("world/memory/zones", rr.Boxes3D(centers=view.zone_centres, half_sizes=view.zone_half_sizes,
                                            colors=[ZONE_RGB]))
    stride = max(1, len(view.points) // MAP_MAX_POINTS)
    xy = view.points[::stride, :2] * np.float32([1, -1])
    rr.log("map/points", rr.Points2D(xy, colors=view.colours_rgb[::stride], radii=0.03))
    rr.log("map/zones", rr.Boxes2D(centers=view.zone_centres[:, :2] * np.float32([1, -1]),
                                   half_sizes=view.zone_half_sizes[:, :2], colors=[ZONE_RGB]))


def draw_path(rr: Any, path_xyz: list[np.ndarray]) -> None:
    path = np.asarray(path_xyz, dtype=np.float32)
    rr.log("world/path", rr.LineStrips3D([path], colors=[PATH_RGB]))
    rr.log("map/path", rr.LineStrips2D([path[:, :2] * np.float32([1, -1])], colors=[PATH_RGB], radii=0.03))
    rr.log("map/robot", rr.Points2D(path[-1:, :2] * np.float32([1, -1]), colors=[(255, 0, 255)], radii=0.12))


def draw_safety(rr: Any, snap: StepSnapshot, zones: SafetyZones | None) -> None:
    """The body, the gate's corridor for this step's move and the monitor's stop and slow zones, in the base frame;
    a zone is drawn bright when its decision fired this step."""
    if snap.T_world_base is not None:
        T = snap.T_world_base
        rr.log("world/base", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
    kinds = {i.get("kind") for i in snap.safety}
    gate_cut = snap.gate_decisions > 0 or bool(snap.gate)
    if zones is not None:
        z = zones
        mid_y, half_y, half_z = (z.left_m - z.right_m) / 2, (z.left_m + z.right_m) / 2, z.height_m / 2
        body_x = (z.front_m - z.rear_m) / 2
        rr.log("world/base/body", rr.Boxes3D(centers=[[body_x, mid_y, half_z]],
                                             half_sizes=[[(z.front_m + z.rear_m) / 2, half_y, half_z]],
                                             colors=[(200, 200, 200)]))
        for name, reach, rgb in (("monitor_slow", z.slow_zone_m, SLOW_RGB), ("monitor_stop", z.stop_zone_m, STOP_RGB)):
            fired = name.removeprefix("monitor_") + "_zone" in kinds
            rr.log(f"world/base/{name}", rr.Boxes3D(
                centers=[[z.front_m + reach / 2, mid_y, ZONE_BOX_HALF_HEIGHT_M]],
                half_sizes=[[reach / 2, half_y, ZONE_BOX_HALF_HEIGHT_M]], colors=[rgb if fired else IDLE_RGB],
                labels=[name.replace("_", " ") + (" (fired)" if fired else "")], show_labels=fired))
        forward = max((abs(m.get("commanded", 0.0)) for m in snap.motions if m.get("kind") == "move"), default=0.0)
        if forward > 0:
            rr.log("world/base/gate", rr.Boxes3D(
                centers=[[z.front_m + forward / 2, mid_y, half_z]], half_sizes=[[forward / 2, half_y, half_z]],
                colors=[GATE_CUT_RGB if gate_cut else GATE_OK_RGB], labels=["gate: " + (snap.gate or "clear")],
                show_labels=gate_cut))
        else:
            rr.log("world/base/gate", rr.Clear(recursive=False))
    if snap.gate:
        rr.log("log/gate", rr.TextLog(f"step {snap.index}: gate: {snap.gate}", level="WARN"))
    for item in snap.safety:
        level = "ERROR" if item.get("kind") in ("stop_zone", "camera_silent") else "WARN"
        rr.log("log/monitor", rr.TextLog(f"step {snap.index}: monitor {item.get('kind')}: {item.get('detail', '')}",
                                         level=level))


def draw_decision(rr: Any, snap: StepSnapshot) -> None:
    text = snap.action_text.strip().replace("\n", " ")
    rr.log("decision/now", rr.TextDocument(f"## step {snap.index}: {snap.action}\n\n{text}",
                                           media_type="text/markdown"))
    rr.log("log/decision", rr.TextLog(f"step {snap.index}: {snap.action}" + (f" ({text})" if text else "")))


def draw_latency(rr: Any, stage_ms: dict[str, float], names: list[str]) -> None:
    """All stages as one multi-series entity (one log call a step, not one per stage); `names` grows in first-seen
    order, a stage absent from a step is 0 there."""
    grew = False
    for stage in stage_ms:
        if stage not in names:
            names.append(stage)
            grew = True
    if grew:
        rr.log("latency", rr.SeriesLines(names=names), static=True)
    if names:
        rr.log("latency", rr.Scalars([stage_ms.get(n, 0.0) for n in names]))
