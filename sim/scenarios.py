"""Scripted scenarios: a base trajectory (one pose per frame) plus world edits scheduled at given steps.

- `static`: spin in room A, walk through the doorway, spin in room B, walk on and look back.
- `dynamic`: look at two objects of room A, go to room B; there (robot away, facing away) one object is removed and
  the other moved; come back and look at their former places, then at the moved object's new place.

Trajectories are built from keyframes (turn in place, then drive straight) and sampled so every keyframe is a frame;
`marks` names the frame of each "look" keyframe so tests and demos can find them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from runtime.errors import ConfigError
from sim.layout import CORRIDOR_HALF_WIDTH_M, WALL_THICKNESS_M
from sim.world import SimObject, SimWorld

STEP_M = 0.3  # default translation per frame
STEP_RAD = math.radians(20.0)  # default rotation per frame
MAX_TURN_PER_FRAME_RAD = math.radians(100.0)  # even when resampled short, a spin shows distinct views
MAX_SPEED_MPS = 0.5  # the frame rate is chosen so no step exceeds these speeds
MAX_TURN_RPS = 0.8
MAX_RATE_HZ = 30.0
# seeds whose views tuned the weight-free segmenter (bench/perception.py), and seeds kept out of any tuning for the
# memory-quality benchmark (bench/memory_quality.py, issue 18)
TUNING_SEEDS = (0, 1, 2)
HELDOUT_SEEDS = (5, 6, 7)
LOOK_DISTANCE_M = (2.0, 4.0)  # from a camera pitched 14 deg down, floor objects closer than ~1.8 m leave the view


@dataclass(frozen=True)
class WorldEdit:
    """A change to the world applied just before the frame at `step` is rendered: "remove" or "move" (to `new_xy`)."""

    step: int
    action: str
    object_id: int
    new_xy: tuple[float, float] | None = None

    def apply(self, world: SimWorld) -> None:
        if self.action == "remove":
            world.remove_object(self.object_id)
        elif self.action == "move":
            assert self.new_xy is not None
            world.move_object(self.object_id, self.new_xy)
        else:
            raise ConfigError(f"unknown world edit {self.action!r}; use 'remove' or 'move'")

    def as_dict(self) -> dict:
        return {"step": self.step, "action": self.action, "object_id": self.object_id, "new_xy": self.new_xy}


@dataclass(frozen=True)
class Scenario:
    """Base poses (x_m, y_m, yaw_rad) per frame, edits by step, the frame rate, named steps and scenario facts."""

    name: str
    poses: tuple[tuple[float, float, float], ...]
    edits: tuple[WorldEdit, ...]
    rate_hz: float
    marks: dict[str, int] = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.poses)

    def edits_at(self, step: int) -> list[WorldEdit]:
        return [e for e in self.edits if e.step == step]

    @property
    def stamps_s(self) -> np.ndarray:
        """Sim time of each frame: step / rate_hz."""
        return np.arange(len(self.poses)) / self.rate_hz

    def pose_at(self, t_s: float) -> tuple[float, float, float]:
        """Base pose at sim time `t_s`, linear between frames (shortest yaw): an odometry stream at any rate.

        Raises `ConfigError` outside [0, last stamp]: a pose is never guessed beyond the trajectory.
        """
        last = (len(self.poses) - 1) / self.rate_hz
        if not 0.0 <= t_s <= last + 1e-9:
            raise ConfigError(f"sim scenario {self.name!r}: t_s={t_s:.3f} lies outside its poses [0, {last:.3f}] s")
        f = min(t_s * self.rate_hz, len(self.poses) - 1.0)
        i = min(int(math.floor(f)), len(self.poses) - 2)
        a = f - i
        (x0, y0, w0), (x1, y1, w1) = self.poses[i], self.poses[i + 1]
        yaw = w0 + a * math.remainder(w1 - w0, 2 * math.pi)
        return x0 + a * (x1 - x0), y0 + a * (y1 - y0), math.remainder(yaw, 2 * math.pi)


class _Keys:
    """Keyframe builder with unwrapped yaw: `turn_to` turns in place the short way, `drive_to` turns then drives."""

    def __init__(self, x: float, y: float, yaw: float) -> None:
        self.keys: list[tuple[float, float, float]] = [(x, y, yaw)]
        self.names: dict[str, int] = {}

    @property
    def here(self) -> tuple[float, float, float]:
        return self.keys[-1]

    def turn_by(self, dyaw: float) -> None:
        x, y, yaw = self.here
        if abs(dyaw) > 1e-9:
            self.keys.append((x, y, yaw + dyaw))

    def turn_to(self, yaw_target: float) -> None:
        yaw = self.here[2]
        self.turn_by(math.remainder(yaw_target - yaw, 2 * math.pi))

    def face(self, x_t: float, y_t: float) -> None:
        x, y, _ = self.here
        self.turn_to(math.atan2(y_t - y, x_t - x))

    def spin(self) -> None:
        self.turn_by(2 * math.pi)  # one keyframe: unwrapped yaw interpolates through the full circle

    def drive_to(self, x_t: float, y_t: float) -> None:
        x, y, _ = self.here
        if math.hypot(x_t - x, y_t - y) < 1e-9:
            return
        self.face(x_t, y_t)
        self.keys.append((x_t, y_t, self.here[2]))

    def mark(self, name: str) -> None:
        self.names[name] = len(self.keys) - 1


def _allocate_steps(costs: np.ndarray, min_steps: np.ndarray, num_frames: int | None, name: str) -> np.ndarray:
    """Frames per keyframe segment: ceil(cost) by default, or `num_frames - 1` split by cost (>= `min_steps` each)."""
    if num_frames is None:
        return np.maximum(min_steps, np.ceil(costs - 1e-9)).astype(int)
    total = num_frames - 1
    if total < min_steps.sum():
        raise ConfigError(f"sim scenario {name!r} needs num_frames >= {int(min_steps.sum()) + 1} (its keyframes)")
    ideal = costs / costs.sum() * total
    steps = np.maximum(min_steps, np.floor(ideal)).astype(int)
    while steps.sum() < total:
        steps[int(np.argmax(ideal - steps))] += 1
    while steps.sum() > total:
        over = np.where(steps > min_steps, steps - ideal, -np.inf)
        steps[int(np.argmax(over))] -= 1
    return steps


def _sample(
    name: str, keys: _Keys, num_frames: int | None
) -> tuple[list[tuple[float, float, float]], list[int], float]:
    """Poses per frame, the frame index of each keyframe, and the frame rate respecting the speed limits."""
    k = np.asarray(keys.keys, dtype=np.float64)
    seg = np.diff(k, axis=0)
    dist = np.hypot(seg[:, 0], seg[:, 1])
    turn = np.abs(seg[:, 2])
    costs = np.maximum(dist / STEP_M, turn / STEP_RAD)
    min_steps = np.maximum(1, np.ceil(turn / MAX_TURN_PER_FRAME_RAD - 1e-9)).astype(int)
    steps = _allocate_steps(costs, min_steps, num_frames, name)
    poses: list[tuple[float, float, float]] = [tuple(k[0])]
    key_frame = [0]
    for i, n in enumerate(steps):
        for j in range(1, n + 1):
            q = k[i] + seg[i] * (j / n)
            poses.append((float(q[0]), float(q[1]), float(q[2])))
        key_frame.append(len(poses) - 1)
    poses = [(x, y, math.remainder(yaw, 2 * math.pi)) for x, y, yaw in poses]
    per_step = np.maximum(dist / steps / MAX_SPEED_MPS, turn / steps / MAX_TURN_RPS)
    rate = float(min(MAX_RATE_HZ, 1.0 / per_step.max()))
    return poses, key_frame, rate


def static(world: SimWorld, num_frames: int | None = None) -> Scenario:
    """A walk through both rooms along the doorway's line, with a full look-around in each room."""
    y = world.layout.door_y_m
    x_door = world.layout.door_x_m
    keys = _Keys(*world.start_pose)
    keys.mark("start")
    keys.spin()
    keys.mark("room_a_seen")
    keys.drive_to(x_door - 2.0, y)
    keys.drive_to(x_door + 1.0, y)
    keys.mark("room_b")
    keys.spin()
    keys.drive_to(x_door + 3.5, y)
    keys.turn_by(math.pi)
    keys.mark("look_back")
    poses, frames, rate = _sample("static", keys, num_frames)
    return Scenario("static", tuple(poses), (), rate, {n: frames[i] for n, i in keys.names.items()}, {"door_y_m": y})


def _blocked(a: np.ndarray, b: np.ndarray, obstacles: list[SimObject], inflate_m: float = 0.05) -> bool:
    """Whether the 2D segment a-b crosses the footprint of any obstacle (sampled every 5 cm)."""
    n = max(2, int(np.linalg.norm(b - a) / 0.05))
    pts = a + (b - a) * np.linspace(0.0, 1.0, n)[:, None]
    for ob in obstacles:
        half = np.asarray(ob.size[:2]) / 2 + inflate_m
        if np.any(np.all(np.abs(pts - np.asarray(ob.xy)) <= half, axis=1)):
            return True
    return False


def _viewpoint(world: SimWorld, target_xy: tuple[float, float], target_id: int, exclude: set[int]) -> float | None:
    """An x on the corridor line (y = door_y, room A) seeing `target_xy` unobstructed from the preferred distance."""
    y = world.layout.door_y_m
    room = world.rooms[0]
    others = [o for o in world.objects if o.id != target_id and o.id not in exclude and o.kind != "mug"]
    best, best_score = None, math.inf
    for x in np.arange(room.x_min + 0.6, room.x_max - 0.6, 0.1):
        d = math.hypot(target_xy[0] - x, target_xy[1] - y)
        if not LOOK_DISTANCE_M[0] <= d <= LOOK_DISTANCE_M[1]:
            continue
        direction = (np.asarray(target_xy) - (x, y)) / d
        end = np.asarray(target_xy) - direction * 0.3  # stop short of the target's own footprint
        if _blocked(np.array([x, y]), end, others):
            continue
        score = abs(d - 2.6)
        if score < best_score:
            best, best_score = float(x), score
    return best


def _free_spot(world: SimWorld, obj: SimObject, avoid: list[tuple[float, float]], rng: np.random.Generator):
    """A free floor spot in room A for `obj`, away from the `avoid` points, or None."""
    room = world.rooms[0]
    y_door = world.layout.door_y_m
    hx, hy = obj.size[0] / 2, obj.size[1] / 2
    margin = WALL_THICKNESS_M / 2 + 0.1
    others = [o for o in world.objects if o.id != obj.id and o.kind != "mug"]
    for _ in range(500):
        x = float(rng.uniform(room.x_min + margin + hx, room.x_max - margin - hx))
        y = float(rng.uniform(room.y_min + margin + hy, room.y_max - margin - hy))
        if abs(y - y_door) < hy + CORRIDOR_HALF_WIDTH_M:
            continue
        if any(math.hypot(x - ax, y - ay) < 1.0 + max(hx, hy) for ax, ay in avoid):
            continue
        if any(
            abs(x - o.xy[0]) < hx + o.size[0] / 2 + 0.2 and abs(y - o.xy[1]) < hy + o.size[1] / 2 + 0.2 for o in others
        ):
            continue
        return x, y
    return None


def _pick_dynamic(world: SimWorld) -> tuple[SimObject, SimObject, tuple[float, float], dict[str, float]]:
    """Choose the object to remove, the one to move, its new spot, and a viewpoint x for each look."""
    rng = np.random.default_rng(world.seed + 1000)
    cands = [o for o in world.objects if o.room == "room_a" and o.kind in ("box", "cylinder", "sphere")]
    order = rng.permutation(len(cands))
    for i in order:
        for j in order:
            removed, moved = cands[i], cands[j]
            if i == j:
                continue
            x_r = _viewpoint(world, removed.xy, removed.id, set())
            x_m = _viewpoint(world, moved.xy, moved.id, set())
            if x_r is None or x_m is None:
                continue
            for _ in range(20):
                spot = _free_spot(world, moved, [removed.xy, moved.xy], rng)
                if spot is None:
                    break
                x_n = _viewpoint(world, spot, moved.id, {removed.id})
                if x_n is not None:
                    return removed, moved, spot, {"removed": x_r, "moved": x_m, "moved_to": x_n}
    raise ConfigError(
        f"sim seed {world.seed}: no pair of room-A objects can be seen for the dynamic scenario; try another seed"
    )


def dynamic(world: SimWorld, num_frames: int | None = None) -> Scenario:
    """Look at two room-A objects, leave for room B (one is removed, the other moved), come back and look again."""
    removed, moved, spot, view_x = _pick_dynamic(world)
    y = world.layout.door_y_m
    x_door = world.layout.door_x_m
    keys = _Keys(view_x["removed"], y, 0.0)
    keys.face(*removed.xy)
    keys.mark("look_removed_before")
    keys.drive_to(view_x["moved"], y)
    keys.face(*moved.xy)
    keys.mark("look_moved_before")
    keys.drive_to(x_door + 2.5, y)
    keys.turn_to(0.0)
    keys.mark("away")  # in room B facing away from the doorway: the edits happen here
    keys.turn_by(math.pi / 2)
    keys.turn_by(math.pi / 2)
    keys.drive_to(view_x["removed"], y)
    keys.face(*removed.xy)
    keys.mark("look_removed_after")
    keys.drive_to(view_x["moved"], y)
    keys.face(*moved.xy)
    keys.mark("look_moved_after")
    keys.drive_to(view_x["moved_to"], y)
    keys.face(*spot)
    keys.mark("look_moved_to_after")
    poses, frames, rate = _sample("dynamic", keys, num_frames)
    marks = {n: frames[i] for n, i in keys.names.items()}
    away = marks["away"]
    edits = (WorldEdit(away, "remove", removed.id), WorldEdit(away, "move", moved.id, (float(spot[0]), float(spot[1]))))
    info = {
        "door_y_m": y,
        "removed_id": removed.id,
        "removed_xy": removed.xy,
        "moved_id": moved.id,
        "moved_from_xy": moved.xy,
        "moved_to_xy": (float(spot[0]), float(spot[1])),
    }
    return Scenario("dynamic", tuple(poses), edits, rate, marks, info)


SCENARIOS = {"static": static, "dynamic": dynamic}


def build_scenario(name: str, world: SimWorld, num_frames: int | None = None) -> Scenario:
    """The scenario `name` ("static" or "dynamic") for this world's layout, optionally resampled to `num_frames`."""
    if name not in SCENARIOS:
        raise ConfigError(f"unknown sim scenario {name!r}; choose one of {sorted(SCENARIOS)}")
    if num_frames is not None and num_frames < 2:
        raise ConfigError(f"sim num_frames must be >= 2, got {num_frames}")
    return SCENARIOS[name](world, num_frames)


def scene_truth(seed: int, name: str, num_frames: int | None = None, width: int = 320, height: int = 240) -> dict:
    """Ground truth for `dynam3d memory eval --objects`: the final object boxes and the scenario's edits (frame =
    the step the edit precedes, old and new boxes), as the JSON docs/memory-quality.md describes."""

    def box(o: SimObject) -> tuple[list[float], list[float]]:
        c, s = np.asarray(o.position), np.asarray(o.size)
        return (c - s / 2).round(4).tolist(), (c + s / 2).round(4).tolist()

    with SimWorld(seed=seed, width=width, height=height) as world:
        scenario = build_scenario(name, world, num_frames)
        changes = []
        for e in scenario.edits:
            old_lo, old_hi = box(world.object(e.object_id))
            e.apply(world)
            change = {"frame": e.step, "action": e.action, "object_id": e.object_id, "old_lo": old_lo, "old_hi": old_hi}
            if e.action == "move":
                change["lo"], change["hi"] = box(world.object(e.object_id))
            changes.append(change)
        objects = [{"id": o.id, "name": o.name, "lo": box(o)[0], "hi": box(o)[1]} for o in world.objects]
    return {"seed": seed, "scenario": name, "frames": len(scenario), "objects": objects, "changes": changes}
