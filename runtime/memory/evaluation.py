"""Memory quality against ground truth (issue 18): purity, coverage, over-segmentation, background share, and for a
changing scene the points left at a removed object's place and whether the moved object's new place got an instance.

Every live point has a *source* label: the instance-mask id at the pixel it came from (reprojection into its
inserting frame; a point lies on its cell's ray whatever depth placed it). An instance is *for* the object that is
the majority of its points' source labels. With object boxes (`SceneTruth.boxes`, the scene's final state) a point
is *right* when it lies in that object's box (grown by `BOX_MARGIN_M`): this measures where the memory put it.
Without boxes, right means its source label is the instance's object.

* `purity_weighted`: over instances for an object, right points / all their points;
* `coverage`: objects (ids > 0 seen in at least `MIN_CELLS` cells) that some instance is for / objects;
* `instances_per_object`: instances for an object / objects so covered (1.0 = no over-segmentation);
* `background_share`: live points with source label 0 (floor, walls, ceiling); `flagged_background_share`: live
  points the memory's own structure test flagged (`store.background`);
* `removed_points_after_revisit`: at the end, live points of a removed object (source label) inserted before the
  removal and lying in its old box, once the place was revisited (its box centre in view within the cull range);
  split into points a later frame showed (culling should have removed them) and points none did (`ChangeTracker`);
* `new_place_instance_found`: a live instance whose majority label is the moved object has its centre over the
  object's new box (x, y; grown by `NEW_PLACE_MARGIN_M`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from runtime.errors import Dynam3DError
from runtime.frames.frame import Frame

BOX_MARGIN_M = 0.05
NEW_PLACE_MARGIN_M = 0.25
MIN_CELLS = 3
REVISIT_RANGE_M = 3.0


@dataclass(frozen=True)
class SceneChange:
    """An edit of the scene applied before memory frame `frame`: "remove", or "move" to the box (`lo`, `hi`)."""

    frame: int
    action: str
    object_id: int
    old_lo: tuple[float, float, float]
    old_hi: tuple[float, float, float]
    lo: tuple[float, float, float] | None = None
    hi: tuple[float, float, float] | None = None


@dataclass
class SceneTruth:
    """Object boxes (world, final state: id -> (lo, hi)) and the changes made while recording."""

    boxes: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    changes: list[SceneChange] = field(default_factory=list)

    @classmethod
    def from_json(cls, data: dict, source: str = "objects file") -> SceneTruth:
        """{"objects": [{"id", "lo", "hi"}], "changes": [{"frame", "action", "object_id", "old_lo", "old_hi",
        "lo"?, "hi"?}]}; raises Dynam3DError naming the key on malformed input."""
        try:
            boxes = {int(o["id"]): (np.asarray(o["lo"], float), np.asarray(o["hi"], float)) for o in data["objects"]}
            changes = [SceneChange(int(c["frame"]), str(c["action"]), int(c["object_id"]), tuple(c["old_lo"]),
                                   tuple(c["old_hi"]), tuple(c["lo"]) if c.get("lo") else None,
                                   tuple(c["hi"]) if c.get("hi") else None) for c in data.get("changes", [])]
        except (KeyError, TypeError, ValueError) as exc:
            raise Dynam3DError(f"{source}: bad objects/changes entry ({exc!r}); see docs/memory-quality.md") from None
        for c in changes:
            if c.action not in ("remove", "move") or (c.action == "move" and c.lo is None):
                raise Dynam3DError(f"{source}: change {c.action!r} of object {c.object_id} needs action remove|move "
                                   "and, for move, the new 'lo'/'hi'")
        return cls(boxes, changes)


def _in_box(p: np.ndarray, lo, hi, margin: float = BOX_MARGIN_M) -> np.ndarray:
    return np.all((p >= np.asarray(lo) - margin) & (p <= np.asarray(hi) + margin), axis=1)


def box_labels(points_world: np.ndarray, boxes: dict[int, tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Label per point: the id of the smallest box holding it (grown by BOX_MARGIN_M), else 0."""
    out = np.zeros(points_world.shape[0], np.int64)
    for oid, (lo, hi) in sorted(boxes.items(), key=lambda kv: -float(np.prod(kv[1][1] - kv[1][0]))):
        out[_in_box(points_world, lo, hi)] = oid
    return out


def reprojected_labels(points_world: np.ndarray, seq: np.ndarray, frames: list[Frame]) -> np.ndarray:
    """Label per point: the instance mask of its inserting frame (`frames[seq]`) at the pixel it projects to."""
    out = np.zeros(points_world.shape[0], np.int64)
    for s in np.unique(seq).tolist():
        if not 0 <= s < len(frames):
            continue
        f = frames[s]
        idx = np.flatnonzero(seq == s)
        R, t = f.T_world_cam[:3, :3], f.T_world_cam[:3, 3]
        pc = (points_world[idx] - t) @ R
        ok = pc[:, 2] > 1e-6
        u = np.round(f.K[0, 0] * pc[:, 0] / np.where(ok, pc[:, 2], 1) + f.K[0, 2]).astype(np.int64)
        v = np.round(f.K[1, 1] * pc[:, 1] / np.where(ok, pc[:, 2], 1) + f.K[1, 2]).astype(np.int64)
        ok &= (u >= 0) & (u < f.width) & (v >= 0) & (v < f.height)
        out[idx[ok]] = np.asarray(f.instance_mask)[v[ok], u[ok]]
    return out


def sees_place(frame: Frame, lo, hi, range_m: float = REVISIT_RANGE_M) -> bool:
    """The box centre is in front of the camera within `range_m` and projects inside the image."""
    c = (np.asarray(lo, float) + np.asarray(hi, float)) / 2
    R, t = frame.T_world_cam[:3, :3], frame.T_world_cam[:3, 3]
    x, y, z = (c - t) @ R
    if not 0 < z <= range_m:
        return False
    u, v = frame.K[0, 0] * x / z + frame.K[0, 2], frame.K[1, 1] * y / z + frame.K[1, 2]
    return bool(0 <= u < frame.width and 0 <= v < frame.height)


def light_state(memory: object) -> dict[str, np.ndarray]:
    """The arrays of a live `Memory` these metrics read (views, no copies), keyed as in `Memory.state()`."""
    store = memory.store
    hw = store.high_water
    return {
        "store.alive": store.alive[:hw], "store.positions": store.positions[:hw], "store.seq": store.seq[:hw],
        "store.instance": store.instance[:hw], "store.background": store.background[:hw],
        "memory.world_dz": memory.world_dz, "memory.trajectory": memory.trajectory,
        "instances.positions": memory.instances.positions,
    }


def memory_points_world(st: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(slots, world positions, seq) of the live points of a memory state (`Memory.state()` or a .d3m's arrays)."""
    live = np.flatnonzero(st["store.alive"].astype(bool))
    pos = st["store.positions"][live].astype(np.float64)
    seq = st["store.seq"][live].astype(np.int64)
    dz = st.get("memory.world_dz", np.zeros(0))
    ok = (seq >= 0) & (seq < dz.size)
    pos[ok, 2] += dz[seq[ok]]
    return live, pos, seq


def quality(st: dict[str, np.ndarray], frames: list[Frame], truth: SceneTruth | None = None) -> dict:
    """Static metrics of a memory state (module docstring). `frames`: the memory's frames in update order."""
    live, pos, seq = memory_points_world(st)
    source = reprojected_labels(pos, seq, frames)
    where = box_labels(pos, truth.boxes) if truth is not None and truth.boxes else source
    owner = st["store.instance"][live].astype(np.int64)
    cells: dict[int, int] = {}
    for f in frames:
        ids, counts = np.unique(np.asarray(f.instance_mask), return_counts=True)
        cell_px = f.width * f.height / 576.0
        for i, c in zip(ids.tolist(), counts.tolist()):
            cells[i] = cells.get(i, 0) + int(c / cell_px)
    objects = {i for i, c in cells.items() if i > 0 and c >= MIN_CELLS}
    if truth is not None and truth.boxes:
        objects &= set(truth.boxes)
    n_inst, pure, total, covered, obj_instances = 0, 0, 0, set(), 0
    for r in np.unique(owner[owner >= 0]).tolist():
        mine = owner == r
        vals, counts = np.unique(source[mine], return_counts=True)
        major = int(vals[counts.argmax()])
        n_inst += 1
        if major not in objects:
            continue
        covered.add(major)
        obj_instances += 1
        pure += int((where[mine] == major).sum())
        total += int(mine.sum())
    flagged = st.get("store.background")
    return {
        "labels_from": "boxes" if truth is not None and truth.boxes else "masks",
        "points": int(live.size),
        "instances": n_inst,
        "object_instances": obj_instances,
        "objects": len(objects),
        "purity_weighted": round(pure / total, 4) if total else None,
        "coverage": round(len(covered) / len(objects), 4) if objects else None,
        "instances_per_object": round(obj_instances / len(covered), 4) if covered else None,
        "background_share": round(float((source == 0).mean()), 4) if live.size else None,
        "flagged_background_share": (round(float(flagged[live].mean()), 4) if flagged is not None and live.size
                                     else None),
        "uncovered_objects": sorted(objects - covered),
    }


def in_range(points_world: np.ndarray, frame: Frame, range_m: float = REVISIT_RANGE_M,
             noise_m: float = 0.1) -> np.ndarray:
    """Per point: visible in the frame: in front within `range_m` (the cull range), inside the image, and not hidden
    behind a nearer surface (valid depth at its nearest pixel and z < depth + `noise_m`)."""
    R, t = frame.T_world_cam[:3, :3], frame.T_world_cam[:3, 3]
    pc = (np.asarray(points_world, float) - t) @ R
    z = pc[:, 2]
    ok = (z > 1e-6) & (z <= range_m)
    zs = np.where(ok, z, 1.0)
    u = np.floor(frame.K[0, 0] * pc[:, 0] / zs + frame.K[0, 2] + 0.5).astype(np.int64)
    v = np.floor(frame.K[1, 1] * pc[:, 1] / zs + frame.K[1, 2] + 0.5).astype(np.int64)
    ok &= (u >= 0) & (u < frame.width) & (v >= 0) & (v < frame.height)
    d = np.zeros(z.size)
    d[ok] = frame.depth_m[v[ok], u[ok]]
    return ok & (d > 0) & (z < d + noise_m)


class ChangeTracker:
    """Follows a memory through a changing recording: a removed object's points left at its place, per frame.

    Stale points are live points of the removed object (source label) inserted before the removal, in its old box.
    `removed_points_after_revisit` counts them at the end once the place was revisited (goal 0). They are split into
    those some later frame had visible (within the cull range, in the image, not occluded: `in_range`), which the
    memory should have culled, and those no later frame showed (too far, or hidden behind another object).
    """

    def __init__(self, truth: SceneTruth) -> None:
        self.truth = truth
        self.history: dict[int, list[int]] = {c.object_id: [] for c in truth.changes if c.action == "remove"}
        self.revisit: dict[int, int | None] = dict.fromkeys(self.history)
        self.seen: dict[int, set[int]] = {oid: set() for oid in self.history}
        self.last: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.frames: list[Frame] = []

    def after_update(self, frame_index: int, frame: Frame, st: dict[str, np.ndarray]) -> None:
        """Call after the memory's update with frame number `frame_index` (0-based, in update order)."""
        self.frames.append(frame)
        live, pos, seq = memory_points_world(st)
        for c in self.truth.changes:
            if c.action != "remove" or frame_index < c.frame:
                continue
            cand = np.flatnonzero(_in_box(pos, c.old_lo, c.old_hi) & (seq < c.frame))
            source = reprojected_labels(pos[cand], seq[cand], self.frames)
            stale = cand[source == c.object_id]
            self.seen[c.object_id].update(live[stale[in_range(pos[stale], frame)]].tolist())
            self.history[c.object_id].append(int(stale.size))
            self.last[c.object_id] = (live[stale], pos[stale])
            if self.revisit[c.object_id] is None and sees_place(frame, c.old_lo, c.old_hi):
                self.revisit[c.object_id] = len(self.history[c.object_id]) - 1

    def report(self, st: dict[str, np.ndarray], frames: list[Frame]) -> dict:
        """Per removed object: stale points at the change, after the first revisit, at the end, and of those at the
        end how many were in range after the change; and the moved objects' new-place check."""
        removed = {}
        for oid, hist in self.history.items():
            at = self.revisit[oid]
            slots = self.last.get(oid, (np.zeros(0, np.int64), None))[0]
            in_rng = int(np.isin(slots, np.fromiter(self.seen[oid], np.int64, len(self.seen[oid]))).sum())
            removed[str(oid)] = {
                "at_change": hist[0] if hist else None,
                "after_first_revisit": hist[at] if at is not None else None,
                "revisited": at is not None,
                "end": hist[-1] if hist else None,
                "end_seen_in_range": in_rng,
                "end_out_of_range": int(slots.size) - in_rng,
            }
        live, pos, seq = memory_points_world(st)
        labels = reprojected_labels(pos, seq, frames)
        owner = st["store.instance"][live].astype(np.int64)
        centres = st["instances.positions"]
        moved = {}
        for c in self.truth.changes:
            if c.action != "move":
                continue
            found = False
            for r in np.unique(owner[owner >= 0]).tolist():
                vals, counts = np.unique(labels[owner == r], return_counts=True)
                if int(vals[counts.argmax()]) != c.object_id:
                    continue
                xy = np.asarray(centres[r][:2], float)
                lo, hi = np.asarray(c.lo[:2]) - NEW_PLACE_MARGIN_M, np.asarray(c.hi[:2]) + NEW_PLACE_MARGIN_M
                found |= bool(np.all((xy >= lo) & (xy <= hi)))
            moved[str(c.object_id)] = found
        revisited = [v for v in removed.values() if v["revisited"]]
        return {
            "removed": removed,
            "removed_points_after_revisit": (sum(v["end"] or 0 for v in revisited)
                                             if revisited and len(revisited) == len(removed) else None),
            "removed_points_seen_after_revisit": sum(v["end_seen_in_range"] for v in revisited),
            "removed_points_never_seen_again": sum(v["end_out_of_range"] for v in removed.values()),
            "new_place_instance_found": all(moved.values()) if moved else None,
            "moved": moved,
        }


def match_frames(st: dict[str, np.ndarray], frames: list[Frame], tol_m: float = 0.01) -> None:
    """Refuse (Dynam3DError) when the memory's camera path is not the one of `frames` (wrong recording/stride)."""
    traj = st["memory.trajectory"].astype(np.float64)
    dz = st.get("memory.world_dz", np.zeros(len(traj)))
    if len(traj) != len(frames):
        raise Dynam3DError(f"the memory has {len(traj)} frames, the recording gives {len(frames)} with these options; "
                           "pass the --stride/--max-frames the memory was explored with")
    for s, f in enumerate(frames):
        cam = traj[s] + np.array([0.0, 0.0, dz[s] if s < len(dz) else 0.0])
        if np.linalg.norm(cam - f.T_world_cam[:3, 3]) > tol_m:
            raise Dynam3DError(f"memory frame {s} was taken at {np.round(cam, 3).tolist()}, recording frame "
                               f"{f.index} at {np.round(f.T_world_cam[:3, 3], 3).tolist()}: not the recording this "
                               "memory was built from (or another --stride)")
