"""The one layout of the view (a rerun blueprint): camera and segments, the memory in 3D, the top-down map, the
decision, the safety decisions and the per-stage latency, on one screen."""

from __future__ import annotations

from typing import Any


def blueprint(rrb: Any) -> Any:
    """The dynam3d layout, built with `rerun.blueprint` (passed in: rerun is an optional extra)."""
    camera = rrb.Vertical(
        rrb.Spatial2DView(origin="camera/image", name="colour + segments"),
        rrb.Spatial2DView(origin="camera/depth", name="depth (m)"),
        name="camera",
    )
    memory = rrb.Spatial3DView(origin="world", name="memory: points by instance, boxes, zones, safety")
    side = rrb.Vertical(
        rrb.Spatial2DView(origin="map", name="top-down map and path"),
        rrb.TextDocumentView(origin="decision/now", name="decided action"),
        rrb.TextLogView(origin="log", name="decisions, gate and monitor"),
        rrb.TimeSeriesView(origin="latency", name="per-stage latency (ms)"),
        row_shares=[3, 1, 2, 2],
    )
    return rrb.Blueprint(rrb.Horizontal(camera, memory, side, column_shares=[1, 2, 1]), collapse_panels=True)
