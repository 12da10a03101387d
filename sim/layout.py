"""Seeded floor plan of the sim: two rooms joined by a doorway, furniture and primitive objects placed without overlap.

Pure data (no pybullet), so a layout can be inspected, compared between seeds and rebuilt exactly from its seed.
Object geometry is a list of parts relative to the object's anchor: the floor point under its centre (z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROOM_SIZE_M = 5.0  # each room is ROOM_SIZE_M x ROOM_SIZE_M
WALL_HEIGHT_M = 2.5
WALL_THICKNESS_M = 0.1
DOOR_WIDTH_M = 1.0
DOOR_HEIGHT_M = 2.1
CORRIDOR_HALF_WIDTH_M = 0.55  # kept free of objects along y = door_y so the scripted walks never hit anything

# Distinct named colours for the primitive objects (RGB in [0, 1]); the seed shuffles which object gets which.
PALETTE = {
    "red": (0.85, 0.12, 0.12),
    "green": (0.15, 0.65, 0.2),
    "blue": (0.15, 0.3, 0.85),
    "yellow": (0.95, 0.85, 0.15),
    "orange": (0.95, 0.5, 0.1),
    "purple": (0.55, 0.2, 0.7),
    "cyan": (0.1, 0.8, 0.85),
    "magenta": (0.9, 0.2, 0.65),
    "white": (0.95, 0.95, 0.95),
    "black": (0.08, 0.08, 0.08),
}
RGB = tuple[float, float, float]
FURNITURE_COLOURS = [(0.55, 0.35, 0.18), (0.4, 0.26, 0.14), (0.7, 0.55, 0.35), (0.35, 0.35, 0.38)]


@dataclass(frozen=True)
class Part:
    """One rigid primitive: `shape` "box" (half_extents), "cylinder" (radius, length along z) or "sphere" (radius)."""

    shape: str
    offset: tuple[float, float, float]
    rgb: tuple[float, float, float]
    half_extents: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0
    length: float = 0.0

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned (lo, hi) corners relative to the anchor."""
        c = np.asarray(self.offset, dtype=np.float64)
        if self.shape == "box":
            h = np.asarray(self.half_extents, dtype=np.float64)
        elif self.shape == "cylinder":
            h = np.array([self.radius, self.radius, self.length / 2.0])
        else:
            h = np.full(3, self.radius)
        return c - h, c + h


@dataclass(frozen=True)
class ObjectSpec:
    """A named object (one instance id in the masks) made of parts, anchored at floor point (x, y, 0) of `room`."""

    name: str
    kind: str
    room: str
    anchor: tuple[float, float, float]
    parts: tuple[Part, ...]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned bounding box (lo, hi)."""
        los, his = zip(*(p.bounds() for p in self.parts))
        a = np.asarray(self.anchor, dtype=np.float64)
        return np.min(los, axis=0) + a, np.max(his, axis=0) + a


@dataclass(frozen=True)
class Room:
    name: str
    x_min: float
    x_max: float
    y_min: float
    y_max: float

    def contains(self, x: float, y: float) -> bool:
        return self.x_min <= x <= self.x_max and self.y_min <= y <= self.y_max


@dataclass(frozen=True)
class Layout:
    """Everything needed to build the world: rooms, the doorway, structure parts (world coordinates) and objects."""

    seed: int
    rooms: tuple[Room, ...]
    door_y_m: float
    structure: tuple[Part, ...]
    objects: tuple[ObjectSpec, ...]

    @property
    def door_x_m(self) -> float:
        return self.rooms[0].x_max


def _box(center: tuple[float, float, float], size: tuple[float, float, float], rgb: tuple[float, float, float]) -> Part:
    return Part("box", tuple(float(c) for c in center), rgb, half_extents=tuple(float(s) / 2.0 for s in size))


def _walls(door_y: float, ceiling: RGB, wall_a: RGB, wall_b: RGB, wall_mid: RGB) -> list[Part]:
    """Ceiling, outer walls (room A's, room B's colour) and the dividing wall with its doorway: both scene families'."""
    L, H, t = ROOM_SIZE_M, WALL_HEIGHT_M, WALL_THICKNESS_M
    parts = [
        _box((L, L / 2, H + 0.01), (2 * L, L, 0.02), ceiling),
        _box((-t / 2, L / 2, H / 2), (t, L + 2 * t, H), wall_a),
        _box((2 * L + t / 2, L / 2, H / 2), (t, L + 2 * t, H), wall_b),
    ]
    for x0, rgb in ((0.0, wall_a), (L, wall_b)):
        parts.append(_box((x0 + L / 2, -t / 2, H / 2), (L, t, H), rgb))
        parts.append(_box((x0 + L / 2, L + t / 2, H / 2), (L, t, H), rgb))
    lo, hi = door_y - DOOR_WIDTH_M / 2, door_y + DOOR_WIDTH_M / 2
    parts.append(_box((L, lo / 2, H / 2), (t, lo, H), wall_mid))
    parts.append(_box((L, (hi + L) / 2, H / 2), (t, L - hi, H), wall_mid))
    parts.append(_box((L, door_y, (DOOR_HEIGHT_M + H) / 2), (t, DOOR_WIDTH_M, H - DOOR_HEIGHT_M), wall_mid))
    return parts


def _legs(w: float, d: float, h: float, leg: float, rgb: RGB) -> list[Part]:
    """Four square legs of side `leg` and height `h` under the corners of a `w` x `d` top."""
    return [_box((sx * (w / 2 - leg), sy * (d / 2 - leg), h / 2), (leg, leg, h), rgb)
            for sx in (-1, 1) for sy in (-1, 1)]


def _structure(door_y: float) -> tuple[Part, ...]:
    """Floor, ceiling, outer walls and the dividing wall with its doorway; each room has its own floor/wall colour."""
    L = ROOM_SIZE_M
    floor_a, floor_b = (0.62, 0.5, 0.38), (0.5, 0.52, 0.55)
    parts = [_box((L / 2, L / 2, -0.01), (L, L, 0.02), floor_a), _box((1.5 * L, L / 2, -0.01), (L, L, 0.02), floor_b)]
    return tuple(parts + _walls(door_y, (0.96, 0.96, 0.96), (0.9, 0.86, 0.76), (0.74, 0.84, 0.92), (0.85, 0.85, 0.82)))


def _table(rng: np.random.Generator, rgb: tuple[float, float, float]) -> tuple[Part, ...]:
    w, d, h = rng.uniform(1.0, 1.4), rng.uniform(0.6, 0.8), rng.uniform(0.72, 0.78)
    top = 0.04
    return (_box((0.0, 0.0, h - top / 2), (w, d, top), rgb), *_legs(w, d, h - top, 0.05, rgb))


def _shelf(rng: np.random.Generator, rgb: tuple[float, float, float]) -> tuple[Part, ...]:
    w, d, h = rng.uniform(0.8, 1.2), rng.uniform(0.3, 0.4), rng.uniform(1.4, 1.8)
    t = 0.03
    parts = [_box((sx * (w / 2 - t / 2), 0.0, h / 2), (t, d, h), rgb) for sx in (-1, 1)]
    for z in np.linspace(t / 2 + 0.05, h - t / 2, 4):
        parts.append(_box((0.0, 0.0, float(z)), (w - 2 * t, d, t), rgb))
    darker = tuple(0.7 * c for c in rgb)
    parts.append(_box((0.0, 0.0, h / 2), (w - 2 * t, 0.01, h), darker))  # back panel (moved to the wall side below)
    return tuple(parts)


def _primitive(kind: str, rng: np.random.Generator, rgb: tuple[float, float, float]) -> tuple[Part, ...]:
    if kind == "box":
        sx, sy, sz = rng.uniform(0.3, 0.6, size=3)
        return (_box((0.0, 0.0, sz / 2), (sx, sy, sz), rgb),)
    if kind == "cylinder":
        r, h = rng.uniform(0.12, 0.25), rng.uniform(0.4, 1.1)
        return (Part("cylinder", (0.0, 0.0, h / 2), rgb, radius=float(r), length=float(h)),)
    r = float(rng.uniform(0.15, 0.3))
    return (Part("sphere", (0.0, 0.0, r), rgb, radius=r),)


def _footprint(parts: tuple[Part, ...]) -> tuple[float, float]:
    his = [p.bounds()[1] for p in parts]
    return float(max(h[0] for h in his)), float(max(h[1] for h in his))


class _Placer:
    """Rejection sampler for axis-aligned footprints inside a room, off the corridor and apart from each other."""

    def __init__(self, rng: np.random.Generator, door_y: float) -> None:
        self.rng = rng
        self.door_y = door_y
        self.taken: list[tuple[float, float, float, float]] = []  # x, y, hx, hy

    def free(self, x: float, y: float, hx: float, hy: float, gap_m: float = 0.2) -> bool:
        if abs(y - self.door_y) < hy + CORRIDOR_HALF_WIDTH_M:
            return False
        return all(
            abs(x - ox) >= hx + ohx + gap_m or abs(y - oy) >= hy + ohy + gap_m for ox, oy, ohx, ohy in self.taken
        )

    def place(self, room: Room, hx: float, hy: float, y_choices: list[float] | None = None) -> tuple[float, float]:
        margin = WALL_THICKNESS_M / 2 + 0.1
        for _ in range(2000):
            x = float(self.rng.uniform(room.x_min + margin + hx, room.x_max - margin - hx))
            if y_choices is not None:
                y = float(y_choices[int(self.rng.integers(len(y_choices)))])
            else:
                y = float(self.rng.uniform(room.y_min + margin + hy, room.y_max - margin - hy))
            if self.free(x, y, hx, hy):
                self.taken.append((x, y, hx, hy))
                return x, y
        raise RuntimeError(f"could not place an object of footprint {2 * hx:.2f}x{2 * hy:.2f} m in {room.name}")


def _against_wall_back(parts: tuple[Part, ...], wall_side: int) -> tuple[Part, ...]:
    """Move the shelf's back panel to the wall side (wall_side -1: wall at lower y, +1: upper y)."""
    *body, back = parts
    _, hi = _footprint(tuple(body))
    off = (back.offset[0], wall_side * (hi - back.half_extents[1]), back.offset[2])
    return (*body, Part("box", off, back.rgb, half_extents=back.half_extents))


def make_layout(seed: int = 0) -> Layout:
    """The seeded two-room layout: a table (with a mug) in room A, a shelf in room B, seven primitives split 4/3."""
    rng = np.random.default_rng(seed)
    L = ROOM_SIZE_M
    rooms = (Room("room_a", 0.0, L, 0.0, L), Room("room_b", L, 2 * L, 0.0, L))
    door_y = float(rng.uniform(1.9, L - 1.9))
    placer = _Placer(rng, door_y)
    colours = list(PALETTE)
    rng.shuffle(colours)
    furniture = [FURNITURE_COLOURS[i] for i in rng.permutation(len(FURNITURE_COLOURS))[:2]]
    objects: list[ObjectSpec] = []

    table = _table(rng, furniture[0])
    hx, hy = _footprint(table)
    tx, ty = placer.place(rooms[0], hx, hy)
    objects.append(ObjectSpec("table", "table", rooms[0].name, (tx, ty, 0.0), table))
    top_z = max(p.bounds()[1][2] for p in table)
    mug_h, mug_r = 0.12, 0.05
    mx = tx + float(rng.uniform(-hx + 0.15, hx - 0.15))
    my = ty + float(rng.uniform(-hy + 0.15, hy - 0.15))
    mug_colour = colours.pop()
    mug = (Part("cylinder", (0.0, 0.0, top_z + mug_h / 2), PALETTE[mug_colour], radius=mug_r, length=mug_h),)
    objects.append(ObjectSpec(f"{mug_colour} mug", "mug", rooms[0].name, (mx, my, 0.0), mug))

    shelf = _shelf(rng, furniture[1])
    hx, hy = _footprint(shelf)
    margin = WALL_THICKNESS_M / 2 + 0.03
    low_y, high_y = margin + hy, L - margin - hy
    sx, sy = placer.place(rooms[1], hx, hy, y_choices=[low_y, high_y])
    shelf = _against_wall_back(shelf, -1 if sy == low_y else 1)
    objects.append(ObjectSpec("shelf", "shelf", rooms[1].name, (sx, sy, 0.0), shelf))

    kinds = ["box", "box", "box", "cylinder", "cylinder", "sphere", "sphere"]
    rng.shuffle(kinds)
    for i, kind in enumerate(kinds):
        room = rooms[0] if i < 4 else rooms[1]
        colour = colours.pop()
        parts = _primitive(kind, rng, PALETTE[colour])
        hx, hy = _footprint(parts)
        x, y = placer.place(room, hx, hy)
        objects.append(ObjectSpec(f"{colour} {kind}", kind, room.name, (x, y, 0.0), parts))
    return Layout(seed=seed, rooms=rooms, door_y_m=door_y, structure=_structure(door_y), objects=tuple(objects))
