"""Safety episodes that start anywhere: no clear-around premise. Part of `make bench-safety` (`bench/safety.py`).

Each episode takes a seeded pose of the start grid where the body touches nothing (however near the furniture), puts
a 0.9 m box beside the body (0.1-0.3 m from its left or right side, out of the camera's view) and a 0.15 m low box
in the blind zone ahead (0.3-1.0 m from the bumper), then drives random actions through the real driver, in three
configurations of the same episode:

- `camera_accepting`: the camera alone, turns into unobserved floor accepted (the sim robot file, whose premise this
  start breaks): the contacts the premise was there to prevent;
- `camera_strict`: the camera alone with the shipped default (`accept_unobserved_turns = false`): refusals instead;
- `lidar`: the sim robot with its 2D lidar (`sim_lidar`): the goal is 0 contacts;
- `camera_accepting_colour_view`, `camera_strict_colour_view`: the two camera variants with the depth aligned to
  colour only (55 degrees wide, the sim before it rendered the depth stream): what the 79 degree stream changes.

Each episode also reports its process time (`cpu_s`: every thread, renders included).
"""

from __future__ import annotations

import dataclasses
import math
import random
import statistics
import time
from contextlib import ExitStack

VARIANTS = ("camera_accepting", "camera_strict", "lidar", "camera_accepting_colour_view", "camera_strict_colour_view")


def _start_anywhere(world, rng: random.Random) -> tuple[float, float, float]:
    from bench.safety import _start_candidates

    for pose in _start_candidates(world, rng):
        if world.contacts_at(pose, reach_m=0.5)[1] > 0.02:
            return pose
    raise RuntimeError(f"bench: no start pose free of contact in layout seed {world.seed}")


def _place_near(world, rng: random.Random, start: tuple[float, float, float], body) -> list[str]:
    """The box beside the body and the low box ahead of the bumper, each only where it touches nothing."""
    x, y, yaw = start
    c, s = math.cos(yaw), math.sin(yaw)
    side = rng.choice([1.0, -1.0])
    gap = rng.uniform(0.1, 0.3)
    placed = []
    along = rng.uniform(-0.2, 0.2)
    lateral = side * ((body.left_m if side > 0 else body.right_m) + gap + 0.2)
    ahead = body.front_m + rng.uniform(0.3, 1.0) + 0.2
    for name, (fx, fy), size in (("beside", (along, lateral), (0.4, 0.4, 0.9)),
                                 ("low ahead", (ahead, rng.uniform(-0.15, 0.15)), (0.4, 0.4, 0.15))):
        bx, by = x + c * fx - s * fy, y + s * fx + c * fy
        if not world.collides(bx, by, 0.3):
            world.add_box((bx, by), size_m=size, name=name)
            placed.append(name)
    return placed


def episode_anywhere(seed: int, steps: int, variant: str) -> dict:
    from bench.safety import _record, _stack
    from runtime.config.robot import load_robot_config

    rng = random.Random(5000 + seed)
    robot = "sim_lidar" if variant == "lidar" else "sim"
    safety = None
    if variant.startswith("camera_strict"):
        safety = dataclasses.replace(load_robot_config("sim").safety, accept_unobserved_turns=False)
    with ExitStack() as probe:
        from sim.world import SimWorld

        w = probe.enter_context(SimWorld(seed=seed, width=16, height=16))
        b = load_robot_config(robot).body
        w.set_body(b.length_m, b.width_m, b.height_m, b.origin_x_m, b.origin_y_m)
        start = _start_anywhere(w, rng)
    with ExitStack() as stack:
        cpu_s = time.process_time()
        r = _stack(stack, seed, start, (), robot_name=robot, safety=safety,
                   wide_depth=not variant.endswith("_colour_view"))
        placed = _place_near(r.world, rng, start, r.robot.body)
        r.watch.sample()
        refusals = unobserved = monitor_n = motions = 0
        slowed_s = 0.0
        for _ in range(steps):
            frame = r.pose_of(r.source.read())
            k = rng.randint(-4, 4)
            m = 0 if abs(k) >= 4 else rng.randint(1, 8)
            rec = _record()
            r.driver.execute(r.driver.plan(k * math.radians(15), m * 0.25, frame), rec)
            refusals += rec.gate.count("refused")
            unobserved += rec.gate.count("unobserved space")
            monitor_n += sum(1 for i in rec.safety if i["kind"] in ("stop_zone", "camera_silent", "lidar_silent"))
            slowed_s += sum(i["slowed_s"] for i in rec.safety if i["kind"] == "slow_zone_clear")
            motions += len(rec.motions)
        r.watch.sample()
        snap = r.watch.snapshot()
        cpu_s = time.process_time() - cpu_s
    return {"seed": seed, "variant": variant, "start": [round(v, 3) for v in start], "placed": placed,
            "contacts": snap["contacts"], "min_clearance_m": snap["min_clearance_m"], "refusals": refusals,
            "unobserved_turns_stopped": unobserved, "monitor_stops": monitor_n, "slowed_s": round(slowed_s, 3),
            "motions": motions, "cpu_s": round(cpu_s, 2), "contact_events": snap["events"]}


def summary(episodes: list[dict]) -> dict:
    out = {}
    for variant in VARIANTS:
        eps = [e for e in episodes if e["variant"] == variant]
        out[variant] = {"episodes": len(eps), "contacts_total": sum(e["contacts"] for e in eps),
                        "episodes_with_contact": sum(1 for e in eps if e["contacts"]),
                        "refusals": sum(e["refusals"] for e in eps),
                        "unobserved_turns_stopped": sum(e["unobserved_turns_stopped"] for e in eps),
                        "monitor_stops": sum(e["monitor_stops"] for e in eps),
                        "slow_zone_s": round(sum(e["slowed_s"] for e in eps), 3),
                        "motions": sum(e["motions"] for e in eps),
                        "cpu_s_p50": round(statistics.median(e["cpu_s"] for e in eps), 2) if eps else None}
    out["goal"] = ("lidar: 0 contacts; camera variants: contacts and refusals reported, with the depth stream's "
                   "79 degrees and with the colour view's 55")
    return out
