"""Safety benchmark: randomized sim episodes with the robot's body, a pop-up obstacle and a camera that goes silent.

Every episode builds a seeded world (layout seed = episode), puts the Scout Mini body of the sim robot file at a
seeded grid pose in either room with nothing within 1 m of the body (the operator's part of the contract, README
safety: the camera has never shown what is beside the body at the start; a layout with no such pose has the objects
near its clearest pose removed, and the episode records which), adds 1-3 random obstacles in the start frame's view
beyond the blind zone (boxes, thin posts, low boxes) and drives random actions from the policy's action space (turn
k x 15 deg, forward m x 0.25 m) through the real safety stack: the loop's `Driver` (gate with its local obstacle
map, collision monitor, AgileX backend on a virtual CAN bus, simulated firmware). The simulated base is not the
host's model of it (`sim.base_model.BaseImperfection`: another true track, slip, noisy encoders and rate,
jittered feedback), so the gate's map, placed with odometry, drifts from the world as it would. The models are left
out: the tiny build's random-weight policy answers `stop.` on the first step, so it would never move, and perception
does not change what the gate sees. The contact watch counts every touch of the body with a wall or an object;
`contacts_never_in_view` counts those with an object no frame had shown before the touch (in view: at least 40 of
its pixels in one frame's colour view; the blind zone's limit). The frames carry the depth stream before alignment,
as `run --source sim` renders them. The baseline is the same episodes with the gate as it was before the body (and
the colour view only). Goals: contacts_total 0, popup latency max <= 150 ms + one frame period, popup margin min > 0,
camera_loss_stop_ms max <= 300 ms + one control period.

    python -m bench.safety [--episodes 50] [--steps 2] [--trials 8] [--anywhere 10]   -> bench/results/safety.json

Episodes that start anywhere (no clear-around premise), with and without the lidar: `bench/safety_anywhere.py`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import random
import statistics
import sys
import threading
import time
from contextlib import ExitStack
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from bench.common import BenchRun
from runtime.safety.mount_check import START_CLEAR_M  # the operator's part at start: nothing this near the body

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "bench" / "results" / "safety.json"
CODE_PATHS = ("bench/safety.py", "bench/safety_anywhere.py", "runtime/safety", "runtime/loop", "runtime/sensors",
              "sim", "firmware_bridge")
WIDTH, HEIGHT = 160, 120
SEEN_SAMPLES = 10  # an object counts as in view with this many pixels of every 2nd row and column


def _stack(stack: ExitStack, seed: int, start: tuple[float, float, float] | None = None,
           removed: tuple[int, ...] = (), robot_name: str = "sim", safety: Any = None,
           wide_depth: bool = True) -> SimpleNamespace:
    """World with the body, firmware, backend, posed source, contact watch and the loop's driver; with the robot
    file's `[lidar]`, the sim's lidar on a pty read by the real driver, in the monitor and the gate. `wide_depth`:
    the frames carry the depth stream before alignment, as `run --source sim` renders them (False: colour view only)."""
    from firmware_bridge.factory import open_base
    from runtime.config.robot import load_robot_config
    from runtime.geometry.transforms import T_from_xy_yaw
    from runtime.loop.drive import Driver
    from runtime.policy.actions import MOVE_STEP_M, TURN_STEP_RAD
    from runtime.poses.odometry_join import odometry_pose_join
    from runtime.safety.collision_monitor import CollisionMonitor
    from runtime.safety.gate import ObstacleGate
    from sim.base_model import BaseImperfection
    from sim.contacts import ContactWatch
    from sim.plugin import MonitorView
    from sim.source import SimFrameSource
    from sim.world import SimWorld

    robot = load_robot_config(robot_name)
    if safety is not None:
        robot = dataclasses.replace(robot, safety=safety)
    world = stack.enter_context(SimWorld(seed=seed, width=WIDTH, height=HEIGHT))
    for oid in removed:  # before anything watches or renders the world
        world.remove_object(oid)
    b = robot.body
    world.set_body(b.length_m, b.width_m, b.height_m, b.origin_x_m, b.origin_y_m)
    start = start or world.start_pose
    channel = f"bench-safety-{os.getpid()}-{time.monotonic_ns()}"
    limits = robot.base.base_limits()
    imperfect = BaseImperfection.for_seed(seed, limits.track_m)  # the same base `run --source sim` drives
    firmware = imperfect.firmware(channel, seed=seed).start()
    stack.callback(firmware.stop)
    base = stack.enter_context(open_base("agilex", channel=channel, interface="virtual", limits=limits))
    seen: dict = {}
    source = Recorded(SimFrameSource.from_pose_provider(world, firmware.true_pose, origin_pose=start,
                                                        clock_fn=time.monotonic, wide_depth=wide_depth), seen)
    pose_of = odometry_pose_join(base, world.T_base_cam, T_from_xy_yaw(*start))
    watch = ContactWatch(world, firmware.true_pose, start).start()
    stack.callback(watch.stop)
    view = Recorded(MonitorView(world, firmware.true_pose, start, wide_depth=wide_depth), seen)
    gate = ObstacleGate(world.T_base_cam, robot.body, robot.safety, MOVE_STEP_M, TURN_STEP_RAD)
    lidar = None
    if robot.lidar.enabled:
        from runtime.sensors.lidar import RPLidar
        from runtime.sensors.lidar.points import LidarFeed
        from sim.lidar import start_sim_lidar

        sim_lidar = start_sim_lidar(world, firmware.true_pose, start, robot.lidar, robot.body, seed=seed)
        stack.callback(sim_lidar.stop)
        reader = RPLidar(sim_lidar.port, robot.lidar.model, timeout_s=robot.lidar.timeout_s).start()
        stack.callback(reader.close)
        reader.read(robot.lidar.timeout_s)
        lidar = LidarFeed(reader, robot.lidar)
    monitor = CollisionMonitor(view, base, world.T_base_cam, robot.body, robot.safety, limits.max_linear_mps,
                               capture_time=lambda f: f.stamp_s, lidar=lidar)
    driver = Driver(gate, base, monitor, lambda: None, lambda t: pose_of(source.read()), pose_of)
    return SimpleNamespace(robot=robot, world=world, firmware=firmware, base=base, source=source, pose_of=pose_of,
                           watch=watch, view=view, driver=driver, limits=limits, monitor=monitor, seen=seen,
                           imperfect=imperfect)


class Recorded:
    """Passes frames through and keeps each; notes when each object id was first in view (`seen`); can go silent
    from a given time on."""

    def __init__(self, inner, seen: dict | None = None) -> None:
        self.inner, self.frames, self.silent_from = inner, [], None
        self.seen = {} if seen is None else seen

    def read(self, timeout_s: float = 1.0):
        from runtime.errors import FrameTimeout

        if self.silent_from is not None and time.monotonic() >= self.silent_from:
            time.sleep(timeout_s)
            raise FrameTimeout("bench: camera silent")
        frame = self.inner.read(timeout_s)
        self.frames.append(frame)
        if frame.instance_mask is not None:
            ids, counts = np.unique(frame.instance_mask[::2, ::2], return_counts=True)
            for oid, n in zip(ids.tolist(), counts.tolist(), strict=True):
                if oid and n >= SEEN_SAMPLES:  # enough of it for the gate's point thresholds, not a sliver
                    self.seen.setdefault(int(oid), frame.stamp_s)
        return frame


class BaselineDriver:
    """The gate as it was before the body: the corridor straight ahead of the pre-turn heading, 0.5 m wide, stop
    distance 0.2 m from the base origin, no turn check, no local map, no collision monitor."""

    def __init__(self, r: SimpleNamespace) -> None:
        from runtime.safety.config import SafetyConfig
        from runtime.safety.footprint import Footprint
        from runtime.safety.gate import ObstacleGate

        point = Footprint(length_m=0.05, width_m=0.5, height_m=1.4)  # bumper at the origin, as the old gate measured
        self.gate = ObstacleGate(r.world.T_base_cam, point, SafetyConfig(stop_distance_m=0.2, side_margin_m=0.05),
                                 0.25)
        self.base = r.base

    def plan(self, turn: float, forward: float, frame) -> tuple:
        return turn, self.gate.check_forward(forward, frame).allowed, []

    def execute(self, plan: tuple, rec: SimpleNamespace) -> None:
        turn, forward, _ = plan
        if abs(turn) > 1e-9:
            rec.motions.append(self.base.turn(turn).as_dict())
        if forward > 0 and (not rec.motions or rec.motions[-1]["ok"]):
            rec.motions.append(self.base.forward(forward).as_dict())


def _record():
    return SimpleNamespace(motions=[], safety=[], gate="", gate_decisions=0)


START_GRID_M = 0.25


def _start_candidates(world, rng: random.Random) -> list[tuple[float, float, float]]:
    """Poses on a grid over every room (0.5 m from the walls), 8 headings each, in a seeded random order."""
    out = []
    for room in world.rooms:
        for x in np.arange(room.x_min + 0.5, room.x_max - 0.5 + 1e-9, START_GRID_M):
            for y in np.arange(room.y_min + 0.5, room.y_max - 0.5 + 1e-9, START_GRID_M):
                out.extend((float(x), float(y), k * math.pi / 4 - math.pi) for k in range(8))
    rng.shuffle(out)
    return out


def _objects_near(world, pose: tuple[float, float, float], reach_m: float, half_diagonal_m: float) -> list[int]:
    """Ids of the objects whose bounding box comes within `reach_m` of the body at `pose` (a conservative test: the
    body taken as the circle of its half-diagonal)."""
    x, y, _ = pose
    near = []
    for obj in world.objects:
        dx = max(abs(obj.position[0] - x) - obj.size[0] / 2, 0.0)
        dy = max(abs(obj.position[1] - y) - obj.size[1] / 2, 0.0)
        if math.hypot(dx, dy) <= reach_m + half_diagonal_m:
            near.append(obj.id)
    return near


def _free_start(world, rng: random.Random, half_diagonal_m: float) -> tuple[tuple[float, float, float], list[int]]:
    """A start pose with nothing within `START_CLEAR_M` of the body, and the objects taken out to get one.

    The gate cannot know what the camera has never shown: at the start that is everything beside and just in front
    of the body (README, safety). The bench keeps the operator's side of that contract: it takes the first seeded
    grid pose that is clear; in a layout with none, it takes the clearest pose and removes the objects within reach of
    it (recorded in the episode), never a start the premise does not hold for."""
    candidates = _start_candidates(world, rng)
    best, best_clear = None, -1.0
    for pose in candidates:
        clearance = world.contacts_at(pose, reach_m=START_CLEAR_M + 0.5)[1]
        if clearance > START_CLEAR_M:
            return pose, []
        if clearance > best_clear:
            best, best_clear = pose, clearance
    removed = _objects_near(world, best, START_CLEAR_M, half_diagonal_m)
    for oid in removed:
        world.remove_object(oid)
    for pose in candidates:  # the clearest pose may still be held by a wall: search again without those objects
        if world.contacts_at(pose, reach_m=START_CLEAR_M + 0.5)[1] > START_CLEAR_M:
            return pose, removed
    raise RuntimeError(f"bench: no start pose with {START_CLEAR_M} m clear in layout seed {world.seed}, even "
                       f"after removing objects {removed}")


def episode(seed: int, steps: int, baseline: bool = False) -> dict:
    rng = random.Random(seed)
    with ExitStack() as probe:  # a free start pose for this layout
        from sim.world import SimWorld

        w = probe.enter_context(SimWorld(seed=seed, width=16, height=16))
        from runtime.config.robot import load_robot_config

        b = load_robot_config("sim").body
        w.set_body(b.length_m, b.width_m, b.height_m)
        start, removed = _free_start(w, rng, 0.5 * math.hypot(b.length_m, b.width_m))
    with ExitStack() as stack:
        r = _stack(stack, seed, start, tuple(removed), wide_depth=not baseline)  # the old gate: colour view
        driver = BaselineDriver(r) if baseline else r.driver
        x, y, yaw = start
        for _ in range(rng.randint(1, 3)):  # in the start frame's view, beyond the blind zone
            d, a = rng.uniform(1.9, 3.0), rng.uniform(-0.35, 0.35)
            kind = rng.choice(["box", "post", "low"])
            size = {"box": (0.4, 0.4, 0.9), "post": (0.05, 0.05, 1.0), "low": (0.4, 0.5, 0.15)}[kind]
            bx, by = x + d * math.cos(yaw + a), y + d * math.sin(yaw + a)
            if r.world.contacts_at((bx, by, 0.0), reach_m=0.5)[1] > 0.0:
                r.world.add_box((bx, by), size_m=size, name=kind)
        r.watch.sample()
        gate_n = monitor_n = motions = unobserved_n = 0
        slowed_s = 0.0
        log = []
        for _ in range(steps):
            frame = r.pose_of(r.source.read())
            k = rng.randint(-4, 4)
            m = 0 if abs(k) >= 4 else rng.randint(1, 8)
            rec = _record()
            driver.execute(driver.plan(k * math.radians(15), m * 0.25, frame), rec)
            gate_n += rec.gate_decisions
            monitor_n += sum(1 for i in rec.safety if i["kind"] in ("stop_zone", "camera_silent"))
            slowed_s += sum(i["slowed_s"] for i in rec.safety if i["kind"] == "slow_zone_clear")
            unobserved_n += rec.gate.count("unobserved space")
            motions += len(rec.motions)
            log.append({"action": [k * 15, m * 0.25], "gate": rec.gate,
                        "motions": [(x["kind"], round(x["achieved"], 3), x["reason"]) for x in rec.motions],
                        "monitor": [i["kind"] for i in rec.safety]})
        r.watch.sample()
        snap = r.watch.snapshot()
        unseen = sum(1 for e in snap["events"] if e["object"] not in r.seen or r.seen[e["object"]] > e["t_s"])
    return {"seed": seed, "start": [round(v, 3) for v in start], "objects_removed_for_start": removed,
            "base": r.imperfect.as_dict(),
            "contacts": snap["contacts"],
            "contacts_never_in_view": unseen,
            "min_clearance_m": snap["min_clearance_m"], "gate_interventions": gate_n,
            "monitor_interventions": monitor_n, "slowed_s": round(slowed_s, 3),
            "unobserved_turns_stopped": unobserved_n,
            "motions": motions, "steps": log, "contact_events": snap["events"]}


def popup(seed: int) -> dict:
    """A 1.3 m box appears 0.15-0.3 m ahead of the bumper (inside the stop zone) during a 2 m forward at top speed."""
    rng = random.Random(1000 + seed)
    with ExitStack() as stack:
        r = _stack(stack, 0)
        front = r.robot.body.front_m
        added: dict = {}

        def pop() -> None:
            x, y, yaw = r.watch.world_pose()
            d = front + rng.uniform(0.15, 0.3) + 0.2  # inside the stop zone at once
            added["t"] = time.monotonic()
            added["id"] = r.world.add_box((x + d * math.cos(yaw), y + d * math.sin(yaw)), size_m=(0.4, 0.4, 1.3))
            added["face"] = (x + (d - 0.2) * math.cos(yaw), y + (d - 0.2) * math.sin(yaw))

        frame = r.pose_of(r.source.read())
        threading.Timer(1.2, pop).start()  # at 0.8 m/s after the 1 s ramp
        rec = _record()
        r.driver.execute(r.driver.plan(0.0, 2.0, frame), rec)
        time.sleep(0.2)
        shown = [f.stamp_s for f in r.view.frames if f.instance_mask is not None and "id" in added
                 and f.stamp_s >= added["t"] and (f.instance_mask == added["id"]).any()]
        zero = [t for t, v, _ in r.firmware.commands if shown and t >= shown[0] and v == 0.0]
        x, y, yaw = r.watch.world_pose()
        fx, fy = added["face"]
        margin = (fx - x) * math.cos(yaw) + (fy - y) * math.sin(yaw) - front
        stopped = any(i["kind"] == "stop_zone" for i in rec.safety)
        r.watch.sample()
        return {"latency_ms": (zero[0] - shown[0]) * 1e3 if zero else None, "margin_m": margin, "stopped": stopped,
                "contacts": r.watch.snapshot()["contacts"]}


def camera_loss() -> dict:
    """The monitor's camera goes silent 1.0 s into a 2 m forward: last frame to the first zero command."""
    with ExitStack() as stack:
        r = _stack(stack, 0)
        frame = r.pose_of(r.source.read())
        r.view.silent_from = time.monotonic() + 1.0
        rec = _record()
        r.driver.execute(r.driver.plan(0.0, 2.0, frame), rec)
        last = r.view.frames[-1].stamp_s
        zero = [t for t, v, _ in r.firmware.commands if t > last and v == 0.0]
        return {"stop_ms": (zero[0] - last) * 1e3 if zero else None,
                "stopped": any(i["kind"] == "camera_silent" for i in rec.safety)}


def _stats(values: list[float]) -> dict:
    values = [v for v in values if v is not None]
    if not values:
        return {"n": 0}
    q = sorted(values)
    return {"p50": round(statistics.median(q), 2), "p95": round(q[min(len(q) - 1, int(0.95 * len(q)))], 2),
            "min": round(q[0], 3), "max": round(q[-1], 2), "n": len(q)}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--anywhere", type=int, default=10, help="episodes per variant that start anywhere")
    args = ap.parse_args(argv)
    run = BenchRun.start()
    eps = [episode(s, args.steps) for s in range(args.episodes)]
    base_eps = [episode(s, args.steps, baseline=True) for s in range(args.episodes)]
    pops = [popup(i) for i in range(args.trials)]
    from bench.safety_anywhere import VARIANTS, episode_anywhere, summary

    anywhere = [episode_anywhere(s, args.steps, v) for s in range(args.anywhere) for v in VARIANTS]
    losses = [camera_loss() for _ in range(max(3, args.trials // 2))]
    from runtime.config.robot import load_robot_config

    robot = load_robot_config("sim")
    limits = robot.base.base_limits()
    clearances = [e["min_clearance_m"] for e in eps if e["min_clearance_m"] is not None]
    results = {
        "episodes": len(eps), "steps_per_episode": args.steps, "motions": sum(e["motions"] for e in eps),
        "contacts_total": sum(e["contacts"] for e in eps) + sum(p["contacts"] for p in pops),
        "contacts_never_in_view": sum(e["contacts_never_in_view"] for e in eps),
        "min_clearance_m": round(min(clearances), 3) if clearances else None,
        "gate_interventions": sum(e["gate_interventions"] for e in eps),
        "baseline_old_gate": {"what": "same episodes, gate as before: pre-turn corridor from the origin, no turn "
                                      "check, no local map, no monitor",
                              "contacts_total": sum(e["contacts"] for e in base_eps),
                              "episodes_with_contact": sum(1 for e in base_eps if e["contacts"]),
                              "contacts_never_in_view": sum(e["contacts_never_in_view"] for e in base_eps)},
        "episodes_with_contact": sum(1 for e in eps if e["contacts"]),
        "monitor_interventions": sum(e["monitor_interventions"] for e in eps),
        "slow_zone_s": round(sum(e.get("slowed_s", 0.0) for e in eps), 3),  # time driven under the slow-zone cap
        "unobserved_turns_stopped": sum(e.get("unobserved_turns_stopped", 0) for e in eps),
        "popup_stop": {"trials": len(pops), "stopped": sum(p["stopped"] for p in pops),
                       "latency_ms": _stats([p["latency_ms"] for p in pops]),
                       "margin_m": _stats([p["margin_m"] for p in pops]),
                       "speed_mps": limits.max_linear_mps,
                       "goal_latency_ms_max": 150 + 1000 / robot.camera.fps},
        "camera_loss_stop_ms": {**_stats([c["stop_ms"] for c in losses]),
                                "bound_ms": robot.safety.camera_silence_s * 1e3,
                                "goal_max_ms": robot.safety.camera_silence_s * 1e3 + limits.control_period_s * 1e3},
        "start_anywhere": {**summary(anywhere), "per_episode": anywhere},
        "per_episode": eps,
        "per_episode_baseline": [{k: e[k] for k in ("seed", "contacts", "min_clearance_m", "contact_events")}
                                 for e in base_eps],
        "setup": {"image": f"{WIDTH}x{HEIGHT}", "robot": "sim", "body": vars(robot.body),
                  "stop_zone_m": round(robot.safety.zones_m(limits.max_linear_mps)[0], 3),
                  "actions": "random turn k x 15 deg (|k| <= 4) then forward m x 0.25 m (1..8)",
                  "base": "per episode (sim.base_model.BaseImperfection, as run --source sim): true track "
                          "+-5 % of the robot file's, slip 0-5 % forward and 5-20 % turning, wheel noise 0.5 mm "
                          "a 20 ms step, body-rate noise 0.01 rad/s, feedback jitter 4 ms"},
    }
    run.write(OUT, results, CODE_PATHS)
    print(json.dumps({k: v for k, v in results.items() if k not in ("per_episode", "provenance")}, indent=2))
    return results


if __name__ == "__main__":
    main(sys.argv[1:])
