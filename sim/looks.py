"""A second family of sim scenes, built to look unlike `sim.layout`: what a segmenter tuned on plain primitives gets
wrong. Checkered surfaces (a table top, blocks, a rug), two-tone robots, a dark car on a light tiled floor, a shelf
with compartments, thin objects (a floor lamp, a coat stand), a striped ball and clutter of touching boxes.

Same `Layout` data as `sim.layout` (two rooms, a doorway), so `SimWorld(layout=make_looks_layout(seed))` renders it
with ground-truth instance masks: every object, whatever its colours and parts, is one instance id. Patterns are
made of coplanar parts of alternating colour (TinyRenderer draws per-body colour; no texture files are needed).

Seed sets per family are fixed here, disjoint, and never mixed: thresholds are tuned on TUNING seeds, figures are
reported on HELDOUT seeds (bench/perception.py).
"""

from __future__ import annotations

import numpy as np

from sim.layout import (
    RGB,
    ROOM_SIZE_M,
    WALL_THICKNESS_M,
    Layout,
    ObjectSpec,
    Part,
    Room,
    _box,
    _footprint,
    _legs,
    _Placer,
    _walls,
)

# Seed sets of both families (the primitive family's are `sim.scenarios.TUNING_SEEDS` / `HELDOUT_SEEDS`).
LOOKS_TUNING_SEEDS = (100, 101, 102)
LOOKS_HELDOUT_SEEDS = (110, 111, 112, 113)

LIGHT_FLOORS = [(0.86, 0.84, 0.78), (0.82, 0.82, 0.84), (0.88, 0.82, 0.72)]
BRIGHT = [(0.85, 0.12, 0.12), (0.15, 0.3, 0.85), (0.95, 0.8, 0.15), (0.15, 0.6, 0.25), (0.95, 0.5, 0.1),
          (0.55, 0.2, 0.7), (0.1, 0.7, 0.8)]
DARK = [(0.08, 0.08, 0.09), (0.12, 0.12, 0.16), (0.1, 0.06, 0.05)]
WOOD = [(0.55, 0.35, 0.18), (0.4, 0.26, 0.14), (0.7, 0.55, 0.35)]


def _shade(rgb: RGB, k: float) -> RGB:
    return tuple(float(min(1.0, max(0.0, c * k))) for c in rgb)  # type: ignore[return-value]


def _pick(rng: np.random.Generator, options: list[RGB]) -> RGB:
    return options[int(rng.integers(len(options)))]


def _checker(center: tuple[float, float, float], size: tuple[float, float, float], cells: tuple[int, int, int],
             rgb_a: RGB, rgb_b: RGB) -> list[Part]:
    """A box split into cells[0] x cells[1] x cells[2] sub-boxes of alternating colour (a checkered surface)."""
    c, s = np.asarray(center, float), np.asarray(size, float)
    step = s / np.asarray(cells)
    parts = []
    for i in range(cells[0]):
        for j in range(cells[1]):
            for k in range(cells[2]):
                at = c - s / 2 + step * (np.array([i, j, k]) + 0.5)
                parts.append(_box(tuple(at), tuple(step), rgb_a if (i + j + k) % 2 == 0 else rgb_b))
    return parts


def _structure(rng: np.random.Generator, door_y: float) -> tuple[Part, ...]:
    """Light floors of 0.5 m tiles in two close tones (a faint texture), light walls, the doorway wall."""
    L = ROOM_SIZE_M
    parts: list[Part] = []
    for x0 in (0.0, L):
        base = _pick(rng, LIGHT_FLOORS)
        parts += _checker((x0 + L / 2, L / 2, -0.01), (L, L, 0.02), (10, 10, 1), base, _shade(base, 0.93))
    return tuple(parts + _walls(door_y, (0.97, 0.97, 0.97), (0.93, 0.92, 0.88), (0.86, 0.9, 0.93), (0.9, 0.9, 0.9)))


def _checkered_table(rng: np.random.Generator) -> list[Part]:
    w, d, h = rng.uniform(1.0, 1.3), rng.uniform(0.6, 0.8), rng.uniform(0.72, 0.78)
    top, leg = 0.04, 0.05
    frame = _pick(rng, WOOD)
    light, dark = (0.92, 0.92, 0.9), _pick(rng, DARK + [(0.7, 0.1, 0.1)])
    n = int(rng.integers(6, 11))
    parts = _checker((0.0, 0.0, h - top / 2), (w, d, top), (n, max(3, round(n * d / w)), 1), light, dark)
    return parts + _legs(w, d, h - top, leg, frame)


def _robot(rng: np.random.Generator) -> list[Part]:
    """A two-tone mobile robot: body of one colour, a lid and a head of another, dark wheels."""
    a, b = rng.choice(len(BRIGHT), 2, replace=False)
    body, lid = BRIGHT[int(a)], (0.93, 0.93, 0.93) if rng.random() < 0.5 else BRIGHT[int(b)]
    lx, ly, lz = rng.uniform(0.4, 0.6), rng.uniform(0.35, 0.5), rng.uniform(0.25, 0.4)
    wheel = 0.06
    parts = [_box((0.0, 0.0, wheel + lz / 2), (lx, ly, lz), body),
             _box((0.0, 0.0, wheel + lz + 0.03), (lx * 0.9, ly * 0.9, 0.06), lid),
             Part("cylinder", (0.0, 0.0, wheel + lz + 0.06 + 0.15), lid, radius=float(ly * 0.25), length=0.3)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_box((sx * lx * 0.3, sy * (ly / 2 + 0.02), wheel), (0.12, 0.04, 2 * wheel), DARK[0]))
    return parts


def _car(rng: np.random.Generator) -> list[Part]:
    """A dark toy car on the light floor: low body, cabin, black wheels."""
    lx, ly = rng.uniform(0.6, 0.9), rng.uniform(0.3, 0.4)
    dark = _pick(rng, DARK)
    glass = (0.25, 0.3, 0.38)
    parts = [_box((0.0, 0.0, 0.14), (lx, ly, 0.14), dark), _box((-0.05, 0.0, 0.28), (lx * 0.5, ly * 0.9, 0.14), glass)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append(_box((sx * lx * 0.32, sy * (ly / 2 + 0.01), 0.07), (0.14, 0.04, 0.14), DARK[0]))
    return parts


def _striped_ball(rng: np.random.Generator) -> list[Part]:
    r = float(rng.uniform(0.2, 0.3))
    a, b = rng.choice(len(BRIGHT), 2, replace=False)
    parts = [Part("sphere", (0.0, 0.0, r), BRIGHT[int(a)], radius=r)]
    for z in (-0.5, 0.0, 0.5):  # bands: thin cylinders just proud of the sphere
        rr = r * float(np.sqrt(1 - z * z)) + 0.004
        parts.append(Part("cylinder", (0.0, 0.0, r + z * r), BRIGHT[int(b)], radius=rr, length=0.05 * r / 0.25))
    return parts


def _checkered_block(rng: np.random.Generator) -> list[Part]:
    s = float(rng.uniform(0.4, 0.6))
    a = _pick(rng, BRIGHT)
    return _checker((0.0, 0.0, s / 2), (s, s, s), (3, 3, 3), a, (0.95, 0.95, 0.95) if rng.random() < 0.5 else DARK[0])


def _shelf(rng: np.random.Generator) -> list[Part]:
    """A shelf with compartments (boards and dividers), its back panel on the wall side (lower y)."""
    w, d, h = rng.uniform(1.0, 1.4), rng.uniform(0.3, 0.4), rng.uniform(1.3, 1.7)
    t = 0.03
    rgb = _pick(rng, WOOD + [(0.92, 0.92, 0.9)])
    parts = [_box((sx * (w / 2 - t / 2), 0.0, h / 2), (t, d, h), rgb) for sx in (-1, 1)]
    for z in np.linspace(t / 2 + 0.05, h - t / 2, int(rng.integers(4, 6))):
        parts.append(_box((0.0, 0.0, float(z)), (w - 2 * t, d, t), rgb))
    for x in np.linspace(-w / 2, w / 2, int(rng.integers(3, 5)))[1:-1]:
        parts.append(_box((float(x), 0.0, h / 2), (t, d, h), rgb))
    parts.append(_box((0.0, -d / 2 + 0.005, h / 2), (w - 2 * t, 0.01, h), _shade(rgb, 0.8)))
    return parts


def _lamp(rng: np.random.Generator) -> list[Part]:
    """A floor lamp: a thin pole on a round foot under a shade (a thin object)."""
    h = float(rng.uniform(1.4, 1.7))
    metal, shade = _pick(rng, DARK), (0.95, 0.9, 0.75)
    return [Part("cylinder", (0.0, 0.0, 0.015), metal, radius=0.16, length=0.03),
            Part("cylinder", (0.0, 0.0, h / 2), metal, radius=0.015, length=h),
            Part("cylinder", (0.0, 0.0, h + 0.1), shade, radius=0.2, length=0.25)]


def _coat_stand(rng: np.random.Generator) -> list[Part]:
    h = float(rng.uniform(1.6, 1.8))
    rgb = _pick(rng, WOOD)
    parts = [Part("cylinder", (0.0, 0.0, h / 2), rgb, radius=0.025, length=h)]
    parts += [_box((sx * 0.12, sy * 0.12, 0.02), (0.3 if sy == 0 else 0.04, 0.04 if sy == 0 else 0.3, 0.04), rgb)
              for sx, sy in ((1, 0), (0, 1))]
    parts.append(_box((0.0, 0.0, h - 0.1), (0.4, 0.03, 0.03), rgb))
    return parts


def _rug(rng: np.random.Generator) -> list[Part]:
    """A striped rug, 1 cm thick: only colour and texture can tell it from the floor."""
    lx, ly = rng.uniform(1.2, 1.6), rng.uniform(0.8, 1.1)
    a, b = _pick(rng, BRIGHT), _pick(rng, DARK)
    n = int(rng.integers(5, 9))
    return _checker((0.0, 0.0, 0.005), (lx, ly, 0.01), (n, 1, 1), a, b)


def _clutter(rng: np.random.Generator) -> list[list[Part]]:
    """Three to four small boxes side by side, touching: each its own instance."""
    out, x = [], 0.0
    for _ in range(int(rng.integers(3, 5))):
        s = rng.uniform(0.15, 0.3, size=3)
        out.append([_box((x + s[0] / 2, 0.0, s[2] / 2), tuple(s), _pick(rng, BRIGHT + DARK))])
        x += float(s[0])
    return [[Part(p.shape, (p.offset[0] - x / 2, *p.offset[1:]), p.rgb, p.half_extents) for p in o] for o in out]


def make_looks_layout(seed: int = 100) -> Layout:
    """The seeded "looks" layout: room A holds the checkered table, a robot, the car, the ball, the rug and clutter;
    room B the shelf, the lamp, the coat stand, a checkered block and a second robot."""
    rng = np.random.default_rng([seed, 0x100C5])
    L = ROOM_SIZE_M
    rooms = (Room("room_a", 0.0, L, 0.0, L), Room("room_b", L, 2 * L, 0.0, L))
    door_y = float(rng.uniform(1.9, L - 1.9))
    placer = _Placer(rng, door_y)
    objects: list[ObjectSpec] = []

    def put(name: str, kind: str, room: Room, parts: list[Part], y_choices: list[float] | None = None) -> None:
        hx, hy = _footprint(tuple(parts))
        x, y = placer.place(room, hx, hy, y_choices)
        objects.append(ObjectSpec(name, kind, room.name, (x, y, 0.0), tuple(parts)))

    put("checkered table", "table", rooms[0], _checkered_table(rng))
    put("two-tone robot", "robot", rooms[0], _robot(rng))
    put("dark car", "car", rooms[0], _car(rng))
    put("striped ball", "sphere", rooms[0], _striped_ball(rng))
    put("striped rug", "rug", rooms[0], _rug(rng))
    shelf = _shelf(rng)
    hy = _footprint(tuple(shelf))[1]
    put("shelf", "shelf", rooms[1], shelf, y_choices=[WALL_THICKNESS_M / 2 + 0.03 + hy])
    put("floor lamp", "lamp", rooms[1], _lamp(rng))
    put("coat stand", "coat_stand", rooms[1], _coat_stand(rng))
    put("checkered block", "box", rooms[1], _checkered_block(rng))
    put("robot", "robot", rooms[1], _robot(rng))
    boxes = _clutter(rng)
    extent = [_footprint(tuple(p for o in boxes for p in o))]
    hx, hy = extent[0]
    cx, cy = placer.place(rooms[int(rng.integers(2))], hx, hy)
    for i, parts in enumerate(boxes):
        objects.append(ObjectSpec(f"clutter box {i}", "box", "room_a" if cx < L else "room_b", (cx, cy, 0.0),
                                  tuple(parts)))
    return Layout(seed=seed, rooms=rooms, door_y_m=door_y, structure=_structure(rng, door_y), objects=tuple(objects))
