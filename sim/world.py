"""`SimWorld`: the seeded two-room pybullet scene, rendered with TinyRenderer (no GUI, no GPU) into RGB, metric z-depth
and ground-truth instance masks from any camera pose, with the world edits the dynamic scenarios need.

Instance ids: every object (table, shelf, primitives, boxes added later) gets its own id >= 1, never reused after a
removal; floor, ceiling and walls are background, id 0. Depth is quantised to the D435 raw unit (1 mm) and set to 0
where nothing lies within `max_range_m`.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from runtime.errors import ConfigError
from runtime.geometry.transforms import T_from_xy_yaw
from sim._pybullet import load_pybullet
from sim.bodies import create_body
from sim.camera import (
    T_COLOR_DEPTH,
    d435_depth_K,
    d435i_K,
    gl_projection_matrix,
    gl_view_matrix,
    linear_depth_m,
    make_T_base_cam,
)
from sim.layout import Layout, ObjectSpec, Part, Room, make_layout

p = load_pybullet()
log = logging.getLogger(__name__)

DEPTH_SCALE_M = 0.001  # D435 raw depth unit
NEAR_M = 0.1
MAX_RANGE_M = 10.0


@dataclass(frozen=True)
class SimObject:
    """An object as the world holds it now: `position` is its bounding-box centre (m), `size` the box's full extents."""

    id: int
    name: str
    kind: str
    room: str
    position: tuple[float, float, float]
    size: tuple[float, float, float]

    @property
    def xy(self) -> tuple[float, float]:
        return self.position[0], self.position[1]


@dataclass
class _Placed:
    spec: ObjectSpec
    bodies: list[int]


class SimWorld:
    """A pybullet DIRECT-mode world built from `make_layout(seed)`; one pybullet client per world, freed by `close()`.

    The default camera sits 1.25 m above the base origin looking forward, pitched down 0.25 rad (14 deg): level, the
    D435's 42 deg vertical field of view would miss the floor and anything under 0.6 m tall within about 3 m.
    """

    def __init__(
        self,
        seed: int = 0,
        width: int = 640,
        height: int = 480,
        *,
        T_base_cam: np.ndarray | None = None,
        camera_height_m: float = 1.25,
        camera_pitch_down_rad: float = 0.25,
        max_range_m: float = MAX_RANGE_M,
        layout: Layout | None = None,
    ) -> None:
        if width < 16 or height < 16:
            raise ConfigError(f"sim image size {width}x{height} is too small; use at least 16x16 (e.g. 640x480)")
        if not NEAR_M < max_range_m <= 60.0:
            raise ConfigError(f"sim max_range_m={max_range_m} must lie in ({NEAR_M}, 60] m; the D435 default is 10")
        self.seed = int(seed)
        self.width = int(width)
        self.height = int(height)
        self.K = d435i_K(self.width, self.height)
        if T_base_cam is None:
            T_base_cam = make_T_base_cam(height_m=camera_height_m, pitch_down_rad=camera_pitch_down_rad)
        self.T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        if self.T_base_cam.shape != (4, 4):
            raise ConfigError(f"T_base_cam must be a 4x4 transform, got shape {self.T_base_cam.shape}")
        self.max_range_m = float(max_range_m)
        self.far_m = self.max_range_m + 2.0
        self.depth_scale_m = DEPTH_SCALE_M
        self.layout = make_layout(self.seed) if layout is None else layout
        self._cid = p.connect(p.DIRECT)
        self._proj = gl_projection_matrix(self.K, self.width, self.height, NEAR_M, self.far_m)
        self._placed: dict[int, _Placed] = {}
        self._body_instance: dict[int, int] = {}
        self._next_id = 1
        self._base_pose = (0.0, 0.0, 0.0)
        self.lock = threading.RLock()  # pybullet calls from the render, contact-watch and edit threads take turns
        self._robot: tuple[int, float, float, float] | None = None  # body id, origin offset x, y, half height
        self._ignore_contact: set[int] = set()  # floor and ceiling: the body rides above the one, under the other
        for part in self.layout.structure:
            body = self._create_body(part, np.zeros(3))
            if not 0.05 < part.offset[2] < 2.4:
                self._ignore_contact.add(body)
        for spec in self.layout.objects:
            self._add(spec)
        self.set_base_pose(*self.start_pose)
        log.debug("sim world seed=%d: %d objects, door at y=%.2f", self.seed, len(self._placed), self.layout.door_y_m)

    # -- construction -------------------------------------------------------------------------------------------
    def _create_body(self, part: Part, anchor: np.ndarray) -> int:
        return create_body(part, anchor, self._cid)

    def _add(self, spec: ObjectSpec) -> int:
        oid = self._next_id
        self._next_id += 1
        anchor = np.asarray(spec.anchor, dtype=np.float64)
        bodies = [self._create_body(part, anchor) for part in spec.parts]
        for b in bodies:
            self._body_instance[b] = oid
        self._placed[oid] = _Placed(spec, bodies)
        return oid

    # -- objects ------------------------------------------------------------------------------------------------
    @property
    def objects(self) -> list[SimObject]:
        """The objects present now, by id."""
        out = []
        for oid, placed in sorted(self._placed.items()):
            lo, hi = placed.spec.bounds()
            out.append(
                SimObject(
                    id=oid,
                    name=placed.spec.name,
                    kind=placed.spec.kind,
                    room=placed.spec.room,
                    position=tuple(float(v) for v in (lo + hi) / 2),
                    size=tuple(float(v) for v in hi - lo),
                )
            )
        return out

    def object(self, object_id: int) -> SimObject:
        """The object with this id; `ConfigError` when it does not exist (never added or already removed)."""
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise ConfigError(f"sim has no object {object_id}; present ids are {sorted(self._placed)}")

    @property
    def rooms(self) -> tuple[Room, ...]:
        return self.layout.rooms

    def room_at(self, x_m: float, y_m: float) -> str | None:
        """Name of the room containing (x, y), or None outside every room."""
        for room in self.rooms:
            if room.contains(x_m, y_m):
                return room.name
        return None

    def remove_object(self, object_id: int) -> None:
        """Take an object out of the world; its id disappears from later masks."""
        with self.lock:
            self._remove_object(object_id)

    def _remove_object(self, object_id: int) -> None:
        self.object(object_id)
        for b in self._placed.pop(object_id).bodies:
            p.removeBody(b, physicsClientId=self._cid)
            del self._body_instance[b]

    def move_object(self, object_id: int, new_xy: tuple[float, float]) -> None:
        """Slide an object (all its parts) so its anchor, the floor point under its centre, is at `new_xy`."""
        with self.lock:
            self._move_object(object_id, new_xy)

    def _move_object(self, object_id: int, new_xy: tuple[float, float]) -> None:
        self.object(object_id)
        placed = self._placed[object_id]
        x, y = (float(v) for v in new_xy)
        old = np.asarray(placed.spec.anchor, dtype=np.float64)
        new = np.array([x, y, old[2]])
        for b in placed.bodies:
            pos, orn = p.getBasePositionAndOrientation(b, physicsClientId=self._cid)
            p.resetBasePositionAndOrientation(b, (np.asarray(pos) + new - old).tolist(), orn, physicsClientId=self._cid)
        room = self.room_at(x, y) or placed.spec.room
        placed.spec = replace(placed.spec, anchor=(x, y, float(old[2])), room=room)

    def add_box(
        self,
        position: tuple[float, ...],
        size_m: tuple[float, float, float] = (0.4, 0.4, 0.6),
        rgb: tuple[float, float, float] = (0.9, 0.45, 0.1),
        name: str | None = None,
    ) -> int:
        """Add an axis-aligned box and return its new instance id.

        `position` (x, y) puts the box on the floor there; (x, y, z) puts its centre at that point.
        """
        size = tuple(float(s) for s in size_m)
        if len(size) != 3 or min(size) <= 0:
            raise ConfigError(f"add_box size_m must be three positive extents in metres, got {size_m}")
        if len(position) == 2:
            x, y = (float(v) for v in position)
            z = size[2] / 2
        elif len(position) == 3:
            x, y, z = (float(v) for v in position)
        else:
            raise ConfigError(f"add_box position must be (x, y) or (x, y, z) in metres, got {position}")
        part = Part("box", (0.0, 0.0, z), tuple(float(c) for c in rgb), half_extents=tuple(s / 2 for s in size))
        spec = ObjectSpec(name or f"box {self._next_id}", "box", self.room_at(x, y) or "outside", (x, y, 0.0), (part,))
        with self.lock:
            return self._add(spec)

    def collides(self, x_m: float, y_m: float, radius_m: float) -> bool:
        """Whether a disc footprint of `radius_m` at (x, y) overlaps a wall or an object (for simulated bases)."""
        boxes = [part.bounds() for part in self.layout.structure if part.offset[2] > 0.05 and part.offset[2] < 2.4]
        boxes += [pl.spec.bounds() for pl in self._placed.values()]
        for lo, hi in boxes:
            if lo[2] > 1.5:  # above a base (the door lintel)
                continue
            dx = max(lo[0] - x_m, 0.0, x_m - hi[0])
            dy = max(lo[1] - y_m, 0.0, y_m - hi[1])
            if dx * dx + dy * dy < radius_m * radius_m:
                return True
        return False

    # -- pose and rendering -------------------------------------------------------------------------------------
    @property
    def start_pose(self) -> tuple[float, float, float]:
        """A free pose in room A on the doorway's line, facing the doorway: where the scenarios and a base begin."""
        return 1.0, float(self.layout.door_y_m), 0.0

    def set_base_pose(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Place the robot base (REP 103: x forward, z up) at (x, y) heading `yaw_rad` about world z."""
        self._base_pose = (float(x_m), float(y_m), float(yaw_rad))

    @property
    def base_pose(self) -> tuple[float, float, float]:
        return self._base_pose

    @property
    def T_world_base(self) -> np.ndarray:
        return T_from_xy_yaw(*self._base_pose)

    @property
    def T_world_cam(self) -> np.ndarray:
        return self.T_world_base @ self.T_base_cam

    def render(self, T_world_cam: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render from an optical-frame camera pose (default: the base pose's camera).

        Returns rgb uint8 HxWx3, depth_m float32 HxW (z-depth, 1 mm steps, 0 = nothing within range) and
        instance_mask uint16 HxW (object ids, 0 = structure or nothing).
        """
        with self.lock:
            return self._render(T_world_cam)

    def render_small(self, T_world_cam: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray,
                                                                                          np.ndarray, np.ndarray]:
        """Render at another (smaller) size with the D435i intrinsics scaled to it: (rgb, depth_m, mask, K). For the
        collision monitor's view: TinyRenderer holds the interpreter while it draws, so a full-size frame at camera
        rate would starve the simulated firmware's and the bridge's threads."""
        K = d435i_K(width, height)
        proj = gl_projection_matrix(K, width, height, NEAR_M, self.far_m)
        with self.lock:
            rgb, depth, mask = self._render(T_world_cam, width, height, proj)
        return rgb, depth, mask, K

    def render_depth_stream(self, T_world_cam: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray,
                                                                                                np.ndarray]:
        """The D435's depth stream before its alignment to colour, for the colour camera at `T_world_cam`: depth_m
        at `width` x `height` through the depth imager (`d435_depth_K`: 79 degrees wide where the colour is 55, 14 mm
        beside it), quantised and range-limited like `render`'s. Returns (depth_m, K_depth, T_color_depth): a
        `Frame.extras["depth_unaligned"]` as the RealSense sources give it. A second render: its cost is the colour's
        at that size."""
        K = d435_depth_K(width, height)
        proj = gl_projection_matrix(K, width, height, NEAR_M, self.far_m)
        T = np.asarray(T_world_cam, dtype=np.float64) @ T_COLOR_DEPTH
        with self.lock:
            depth = self._render(T, width, height, proj, depth_only=True)[1]
        return depth, K, T_COLOR_DEPTH.copy()

    def _render(self, T_world_cam: np.ndarray | None, width: int | None = None, height: int | None = None,
                proj: list[float] | None = None, depth_only: bool = False) -> tuple[Any, np.ndarray, Any]:
        if self._cid is None:
            raise ConfigError("this SimWorld is closed; create a new one to render")
        T = self.T_world_cam if T_world_cam is None else np.asarray(T_world_cam, dtype=np.float64)
        if T.shape != (4, 4):
            raise ConfigError(f"render needs a 4x4 T_world_cam, got shape {T.shape}")
        w, h = (self.width, self.height) if width is None else (width, height)
        _, _, rgba, depth_buf, seg = p.getCameraImage(
            w,
            h,
            viewMatrix=gl_view_matrix(T),
            projectionMatrix=self._proj if proj is None else proj,
            renderer=p.ER_TINY_RENDERER,
            shadow=0,
            lightDirection=[0.4, 0.6, 1.0],
            lightAmbientCoeff=0.7,
            lightDiffuseCoeff=0.4,
            lightSpecularCoeff=0.05,
            flags=p.ER_NO_SEGMENTATION_MASK if depth_only else 0,
            physicsClientId=self._cid,
        )
        z = linear_depth_m(np.asarray(depth_buf, dtype=np.float64).reshape(h, w), NEAR_M, self.far_m)
        raw = np.where(np.isfinite(z) & (z <= self.max_range_m), np.rint(z / self.depth_scale_m), 0.0)
        depth_m = (raw.astype(np.uint16).astype(np.float32) * np.float32(self.depth_scale_m)).astype(np.float32)
        if depth_only:
            return None, depth_m, None
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)
        rgb = np.ascontiguousarray(rgba[..., :3])
        seg = np.asarray(seg, dtype=np.int64).reshape(h, w)
        lut = np.zeros(max(self._body_instance, default=0) + 2, dtype=np.uint16)
        for body, oid in self._body_instance.items():
            lut[body + 1] = oid
        body = np.where(seg >= 0, seg & 0xFFFFFF, -1)  # low 24 bits: body id (-1: nothing drawn)
        body = np.where(body < lut.size - 1, body, -1)  # bodies past the table are structure
        mask = lut[body + 1]
        return rgb, depth_m, mask

    # -- the robot's body --------------------------------------------------------------------------------------------
    def set_body(self, length_m: float, width_m: float, height_m: float, origin_x_m: float = 0.0,
                 origin_y_m: float = 0.0) -> None:
        """Give the robot a box body (collision only: the camera does not see it), for `contacts_at`.

        `origin_x_m`/`origin_y_m` are the base origin minus the body centre. The box rides 1 cm above the floor."""
        if min(length_m, width_m, height_m) <= 0:
            raise ConfigError(f"sim body extents must be > 0, got {length_m} x {width_m} x {height_m}")
        with self.lock:
            if self._robot is not None:
                p.removeBody(self._robot[0], physicsClientId=self._cid)
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[length_m / 2, width_m / 2, height_m / 2],
                                         physicsClientId=self._cid)
            body = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=col, baseVisualShapeIndex=-1,
                                     basePosition=[0.0, 0.0, -10.0], physicsClientId=self._cid)
            self._robot = (body, float(origin_x_m), float(origin_y_m), height_m / 2 + 0.01)

    def contacts_at(self, pose: tuple[float, float, float], reach_m: float = 3.0) -> tuple[list[int], float]:
        """Put the body at base pose (x, y, yaw) and return (ids of the objects it touches, 0 for structure such as
        walls; the clearance to the nearest wall or object within `reach_m`, `reach_m` when none)."""
        if self._robot is None:
            raise ConfigError("the sim robot has no body; call set_body() first")
        body, ox, oy, hz = self._robot
        x, y, yaw = (float(v) for v in pose)
        c, s = math.cos(yaw), math.sin(yaw)
        centre = [x - c * ox + s * oy, y - s * ox - c * oy, hz]
        touching, clearance = [], reach_m
        with self.lock:
            orn = p.getQuaternionFromEuler([0.0, 0.0, yaw])
            p.resetBasePositionAndOrientation(body, centre, orn, physicsClientId=self._cid)
            for other in range(p.getNumBodies(physicsClientId=self._cid)):
                uid = p.getBodyUniqueId(other, physicsClientId=self._cid)
                if uid == body or uid in self._ignore_contact:
                    continue
                pts = p.getClosestPoints(body, uid, distance=reach_m, physicsClientId=self._cid)
                d = min((pt[8] for pt in pts), default=reach_m)
                clearance = min(clearance, max(d, 0.0))
                if d <= 0.0:
                    touching.append(self._body_instance.get(uid, 0))
        return touching, clearance

    # -- lifetime -----------------------------------------------------------------------------------------------
    def close(self) -> None:
        """Disconnect the pybullet client. Safe to call twice."""
        if self._cid is not None:
            try:
                p.disconnect(physicsClientId=self._cid)
            except p.error:  # already gone (interpreter shutdown)
                pass
            self._cid = None

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - never raise from a finaliser
            pass
