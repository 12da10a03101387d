"""Running a memory over a recording with ground truth and scoring it (`dynam3d memory eval`, bench/memory_quality.py).

Perception (CLIP features, segments) is computed once per frame by the caller, so one recording can be scored under
several compat profiles and segment sources with the same inputs. See `evaluation.py` for the metrics.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from runtime.compat import CompatProfile
from runtime.errors import Dynam3DError
from runtime.frames.frame import Frame
from runtime.memory.config import MemoryConfig
from runtime.memory.evaluation import (
    ChangeTracker,
    SceneTruth,
    in_range,
    light_state,
    memory_points_world,
    quality,
    sees_place,
)
from runtime.memory.memory import Memory
from runtime.memory.networks import MemoryNetworks


def posed_frames(source: Iterable[Frame], stride: int = 1, max_frames: int | None = None) -> list[Frame]:
    """The frames a memory is built from (as `explore` picks them): every `stride`-th, posed, with instance masks."""
    out: list[Frame] = []
    for i, frame in enumerate(source):
        if i % stride or frame.T_world_cam is None:
            continue
        if frame.instance_mask is None:
            raise Dynam3DError(f"frame {frame.index} from {frame.source} has no instance mask; memory eval needs a "
                               "recording with ground-truth masks (TUM mask.txt or MCAP /camera/instance_mask)")
        out.append(frame)
        if max_frames and len(out) >= max_frames:
            break
    if not out:
        raise Dynam3DError("the recording has no posed frames; nothing to evaluate")
    return out


def run_and_score(
    frames: list[Frame],
    features: list[np.ndarray],
    segments: list[np.ndarray],
    networks: MemoryNetworks,
    profile: CompatProfile,
    truth: SceneTruth | None = None,
    config: MemoryConfig | None = None,
) -> tuple[dict, Memory]:
    """Feed the frames to a fresh memory, following removals per frame; returns (metrics, memory)."""
    mem = Memory(networks, profile, config or MemoryConfig(feature_dim=int(networks.feature_dim)))
    tracker = ChangeTracker(truth) if truth is not None and truth.changes else None
    for i, (frame, feats, segs) in enumerate(zip(frames, features, segments, strict=True)):
        mem.update(frame, feats, segs)
        if tracker is not None:
            tracker.after_update(i, frame, light_state(mem))
    st = light_state(mem)
    out = {"profile": profile.name, **quality(st, frames, truth)}
    if tracker is not None:
        out.update(tracker.report(st, frames))
    return out, mem


def score_saved(arrays: dict[str, np.ndarray], frames: list[Frame], truth: SceneTruth | None) -> dict:
    """Metrics of a saved memory's final state; removals are judged at the end (a revisit anywhere after them)."""
    out = quality(arrays, frames, truth)
    if truth is not None and truth.changes:  # no per-frame history: the end state against every later view
        tracker = ChangeTracker(truth)
        last = len(frames) - 1
        tracker.frames = list(frames[:last])
        tracker.after_update(last, frames[last], arrays)
        for c in truth.changes:
            if c.action != "remove" or c.object_id not in tracker.last:
                continue
            slots, spos = tracker.last[c.object_id]
            seen = np.zeros(slots.size, bool)
            for f in frames[c.frame:]:
                seen |= in_range(spos, f)
            tracker.seen[c.object_id] = set(slots[seen].tolist())
            if any(sees_place(f, c.old_lo, c.old_hi) for f in frames[c.frame:]):
                tracker.revisit[c.object_id] = 0
        out.update(tracker.report(arrays, frames))
    return out


def write_labelled_topdown(st: dict[str, np.ndarray], frames: list[Frame], truth: SceneTruth | None,
                           out: Path) -> Path:
    """Top-down PNG of the live points coloured by ground-truth label (background grey), camera path in red."""
    from runtime.memory.evaluation import box_labels, reprojected_labels
    from runtime.memory.topdown import render_topdown

    live, pos, seq = memory_points_world(st)
    labels = box_labels(pos, truth.boxes) if truth is not None and truth.boxes else reprojected_labels(pos, seq, frames)
    n = live.size
    arrays = {
        "store.alive": np.ones(n, bool), "store.positions": pos.astype(np.float32),
        "store.instance": np.where(labels > 0, labels, -1).astype(np.int32),
        "memory.trajectory": np.stack([f.T_world_cam[:3, 3] for f in frames]).astype(np.float32),
        "zones.alive": np.zeros(0, bool), "zones.positions": np.zeros((0, 3), np.float32),
        "instances.alive": np.zeros(0, bool), "instances.positions": np.zeros((0, 3), np.float32),
    }
    return render_topdown(arrays, out)
