"""The simulated world: layout from a seed, and rendered depth / masks checked against known geometry."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="needs the [sim] extra")

from runtime.errors import ConfigError
from runtime.geometry.transforms import T_from_xy_yaw as T_world_base_from_pose
from sim.camera import d435i_K, deproject, make_T_base_cam
from sim.layout import make_layout
from sim.world import SimWorld
from tests.conftest import REPO


@pytest.fixture(scope="module")
def world() -> SimWorld:
    w = SimWorld(seed=0, width=320, height=240)
    yield w
    w.close()


def _level_camera(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    """A level optical-frame camera at (x, y, z) looking along yaw."""
    T = T_world_base_from_pose(x, y, yaw) @ make_T_base_cam(height_m=0.0, pitch_down_rad=0.0)
    T[2, 3] = z
    return T


def _footprints_overlap(a, b) -> bool:
    (alo, ahi), (blo, bhi) = a, b
    return bool(np.all(alo[:2] < bhi[:2]) and np.all(blo[:2] < ahi[:2]))


def test_layout_has_two_rooms_a_doorway_and_eight_distinct_objects(world: SimWorld) -> None:
    layout = world.layout
    assert len(layout.rooms) >= 2
    a, b = layout.rooms[:2]
    assert a.x_max == b.x_min, "the rooms share the dividing wall"
    assert a.y_min + 0.5 < layout.door_y_m < a.y_max - 0.5
    objs = world.objects
    assert len(objs) >= 8
    assert len({o.name for o in objs}) == len(objs), "object names (colour + kind) are distinct"
    assert {"table", "shelf", "box", "cylinder", "sphere"} <= {o.kind for o in objs}
    assert {o.room for o in objs} >= {a.name, b.name}
    for o in objs:
        room = next(r for r in layout.rooms if r.name == o.room)
        assert room.contains(*o.xy), f"{o.name} at {o.xy} lies outside {room.name}"
    specs = [s for s in layout.objects if s.kind != "mug"]  # the mug stands on the table
    for i, s in enumerate(specs):
        for t in specs[i + 1 :]:
            assert not _footprints_overlap(s.bounds(), t.bounds()), f"{s.name} overlaps {t.name}"


def test_layout_follows_its_seed() -> None:
    first, again, other = make_layout(0), make_layout(0), make_layout(1)
    assert first == again
    pos0 = np.array([o.anchor for o in first.objects])
    pos1 = np.array([o.anchor for o in other.objects])
    assert np.abs(pos0 - pos1).max() > 0.5
    assert first.door_y_m != other.door_y_m
    assert [o.name for o in first.objects] != [o.name for o in other.objects]


def test_same_seed_renders_bit_identical_images() -> None:
    with SimWorld(seed=3, width=160, height=120) as w1, SimWorld(seed=3, width=160, height=120) as w2:
        for a, b in zip(w1.render(), w2.render()):
            np.testing.assert_array_equal(a, b)
    with SimWorld(seed=4, width=160, height=120) as w3, SimWorld(seed=3, width=160, height=120) as w4:
        w3.set_base_pose(2.5, w3.layout.door_y_m, 1.2)
        w4.set_base_pose(2.5, w4.layout.door_y_m, 1.2)
        assert not np.array_equal(w3.render()[1], w4.render()[1])


def test_intrinsics_are_d435i_colour_and_scale_with_resolution() -> None:
    K = d435i_K(640, 480)
    assert K[0, 0] == pytest.approx(615.0) and K[1, 1] == pytest.approx(615.0)
    assert K[0, 2] == pytest.approx(320.0) and K[1, 2] == pytest.approx(240.0)
    K2 = d435i_K(320, 240)
    assert K2[0, 0] == pytest.approx(307.5)
    # the optical centre stays on the same ray: pixel centre convention (c + 0.5) * s - 0.5
    assert K2[0, 2] == pytest.approx(159.75) and K2[1, 2] == pytest.approx(119.75)


@pytest.mark.parametrize("width,height", [(640, 480), (320, 240)])
def test_box_face_reads_back_its_distance(width: int, height: int) -> None:
    with SimWorld(seed=0, width=width, height=height) as w:
        y = w.layout.door_y_m
        face_x = 3.0  # camera at x=1.0: the face lies 2.000 m ahead
        bid = w.add_box((face_x + 0.2, y, 1.2), size_m=(0.4, 0.8, 0.6), name="target")
        depth_mask = w.render(_level_camera(1.0, y, 1.2, 0.0))
        _, depth, mask = depth_mask
        on = mask == bid
        # face spans |y| <= 0.4 and |z| <= 0.3 at 2 m: u within +-fx*0.2, v within +-fy*0.15 of the centre
        fx = w.K[0, 0]
        assert abs(on.sum() - (2 * fx * 0.2) * (2 * fx * 0.15)) / on.sum() < 0.03
        np.testing.assert_allclose(depth[on], 2.0, atol=0.0011)
        # z-depth, not range: the corner pixels of the face read the same 2 m as the centre
        vs, us = np.nonzero(on)
        assert depth[vs.min(), us.min()] == pytest.approx(2.0, abs=0.0011)
        # 3.4567 m quantises to the 1 mm raw unit
        w.move_object(bid, (face_x + 1.4567 + 0.2, y))
        w.remove_object(bid)
        bid2 = w.add_box((face_x + 1.4567 + 0.2, y, 1.2), size_m=(0.4, 0.8, 0.6))
        _, depth, mask = w.render(_level_camera(1.0, y, 1.2, 0.0))
        np.testing.assert_allclose(depth[mask == bid2], 3.457, atol=1e-6)


def test_deprojected_pixels_land_on_the_objects(world: SimWorld) -> None:
    """Every object pixel, deprojected with K and T_world_cam, lies on its object's bounding box."""
    y = world.layout.door_y_m
    bid = world.add_box((2.6, y - 0.1, 0.9), size_m=(0.3, 0.5, 0.4), name="probe")
    try:
        seen = set()
        for x, yaw in [(1.0, 0.3), (1.0, -0.4), (1.5, 1.4), (4.0, -1.6), (4.0, 2.6), (6.0, 0.0), (8.0, 1.5)]:
            world.set_base_pose(x, y, yaw)
            T = world.T_world_cam
            _, depth, mask = world.render(T)
            for obj in world.objects:
                vs, us = np.nonzero((mask == obj.id) & (depth > 0))
                if len(vs) < 30:
                    continue
                seen.add(obj.id)
                pts = deproject(world.K, T, us, vs, depth[vs, us])
                lo = np.asarray(obj.position) - np.asarray(obj.size) / 2
                hi = np.asarray(obj.position) + np.asarray(obj.size) / 2
                tol = 0.02 + 0.003 * depth[vs, us][:, None]  # a pixel at z spans about z / f
                inside = np.all((pts >= lo - tol) & (pts <= hi + tol), axis=1)
                assert inside.mean() > 0.995, f"{obj.name}: {1 - inside.mean():.1%} of pixels off the object"
        assert bid in seen
        assert len(seen) >= 6, f"only {len(seen)} objects seen from the probe poses"
        # the probe box's front face (x = 2.45) is where its pixels say it is
        world.set_base_pose(1.0, y, 0.0)
        T = world.T_world_cam
        _, depth, mask = world.render(T)
        vs, us = np.nonzero(mask == bid)
        pts = deproject(world.K, T, us, vs, depth[vs, us])
        front = pts[np.abs(pts[:, 0] - 2.45) < 0.01]
        assert len(front) > 0.8 * len(pts)
        assert front[:, 1].min() == pytest.approx(y - 0.35, abs=0.02)
        assert front[:, 1].max() == pytest.approx(y + 0.15, abs=0.02)
        assert front[:, 2].max() == pytest.approx(1.1, abs=0.02)
    finally:
        world.remove_object(bid)


def test_floor_pixels_deproject_onto_the_floor_plane(world: SimWorld) -> None:
    """The camera height and downward pitch of T_base_cam put floor pixels on z = 0 in the world."""
    world.set_base_pose(*world.start_pose)
    T = world.T_world_cam
    _, depth, mask = world.render(T)
    h = world.height
    vs, us = np.nonzero((mask[h - h // 6 :] == 0) & (depth[h - h // 6 :] > 0))
    vs = vs + h - h // 6
    pts = deproject(world.K, T, us, vs, depth[vs, us])
    assert len(pts) > 0.8 * (h // 6) * world.width
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=0.005)
    # the bottom row's centre is where the pitched ray meets the floor: h / tan(pitch + half the vertical fov)
    angle = 0.25 + np.arctan((h - 1 - world.K[1, 2]) / world.K[1, 1])
    ahead = np.hypot(*(pts[np.argmin(np.abs(us - world.K[0, 2]) + np.abs(vs - (h - 1)))][:2] - world.start_pose[:2]))
    assert ahead == pytest.approx(1.25 / np.tan(angle), abs=0.01)


def test_a_world_without_objects_renders_background_only() -> None:
    empty = replace(make_layout(5), objects=())
    with SimWorld(seed=5, width=64, height=48, layout=empty) as w:
        assert w.objects == []
        _, depth, mask = w.render()
        assert not mask.any() and depth.max() > 0
        bid = w.add_box((3.0, w.layout.door_y_m))
        _, _, mask = w.render()
        assert bid == 1 and (mask == 1).any()


def test_depth_is_quantised_zero_beyond_range_and_structure_is_background() -> None:
    with (
        SimWorld(seed=0, width=160, height=120) as near,
        SimWorld(seed=0, width=160, height=120, max_range_m=4.0) as cut,
    ):
        pose = (1.0, near.layout.door_y_m, 0.0)  # looking through the doorway at the far wall of room B (9 m)
        near.set_base_pose(*pose)
        cut.set_base_pose(*pose)
        _, d_full, mask = near.render()
        _, d_cut, _ = cut.render()
    assert d_full.dtype == np.float32
    raw = d_full / 0.001
    np.testing.assert_allclose(raw, np.rint(raw), atol=1e-3)
    assert d_full.max() > 8.5 and d_full.max() <= 10.0
    far = d_full > 4.0
    assert far.any()
    assert np.all(d_cut[far] == 0.0)
    kept = ~far & (d_full > 0)
    np.testing.assert_allclose(d_cut[kept], d_full[kept], atol=0.0011)  # another far plane: 1 mm rounding may differ
    assert mask.dtype == np.uint16
    assert np.all(mask[d_full > 8.5] == 0), "walls, floor and ceiling are background (id 0)"


def test_world_edits(world: SimWorld) -> None:
    y = world.layout.door_y_m
    world.set_base_pose(1.0, y, 0.0)
    bid = world.add_box((3.0, y), size_m=(0.4, 0.4, 0.8))
    assert world.object(bid).position == pytest.approx((3.0, y, 0.4))
    _, _, mask = world.render()
    assert (mask == bid).sum() > 100
    world.move_object(bid, (3.0, y + 3.0))  # out of the corridor, beside the camera's view
    assert world.object(bid).xy == pytest.approx((3.0, y + 3.0))
    _, _, mask = world.render()
    assert not (mask == bid).any()
    world.remove_object(bid)
    assert bid not in {o.id for o in world.objects}
    with pytest.raises(ConfigError, match=f"no object {bid}"):
        world.remove_object(bid)
    with pytest.raises(ConfigError, match="no object 999"):
        world.move_object(999, (1.0, 1.0))
    new = world.add_box((3.0, y))
    assert new > bid, "ids are never reused"
    world.remove_object(new)


def test_bad_arguments_give_clear_errors() -> None:
    with pytest.raises(ConfigError, match="too small"):
        SimWorld(width=8, height=8)
    with pytest.raises(ConfigError, match="max_range_m"):
        SimWorld(width=64, height=48, max_range_m=0.05)
    with SimWorld(width=64, height=48) as w:
        with pytest.raises(ConfigError, match="size_m"):
            w.add_box((1.0, 1.0), size_m=(0.4, -1.0, 0.2))
        with pytest.raises(ConfigError, match="position"):
            w.add_box((1.0,))
        with pytest.raises(ConfigError, match="4x4"):
            w.render(np.eye(3))
    w.close()
    with pytest.raises(ConfigError, match="closed"):
        w.render()


def test_collides_with_walls_and_objects_not_the_corridor(world: SimWorld) -> None:
    y = world.layout.door_y_m
    assert not world.collides(1.0, y, 0.3)
    assert not world.collides(world.layout.door_x_m, y, 0.3), "the doorway is open"
    assert world.collides(world.layout.door_x_m, y + 1.2, 0.3), "beside the doorway is wall"
    assert world.collides(0.1, y, 0.3)
    table = next(o for o in world.objects if o.kind == "table")
    assert world.collides(*table.xy, 0.2)


def test_import_prints_no_banner() -> None:
    out = subprocess.run(
        [sys.executable, "-c", "import sim.world"], cwd=REPO, capture_output=True, text=True, timeout=60, check=True
    )
    assert out.stdout == "" and out.stderr == ""


@pytest.mark.parametrize("width,height", [(640, 480), (320, 240)])
def test_box_face_covers_exactly_the_pixels_K_predicts(width: int, height: int) -> None:
    """Face edges placed half-way between pixel centres: the mask must be exactly the pixels inside them."""
    with SimWorld(seed=0, width=width, height=height) as w:
        K, y0, z0, dist = w.K, w.layout.door_y_m, 1.2, 2.0
        s = width / 640
        u_lo, u_hi, v_lo, v_hi = 200.5 * s, 440.5 * s, 150.5 * s, 330.5 * s
        # optical x right = world -y, optical y down = world -z (camera looking along +x)
        y_left, y_right = y0 - (u_lo - K[0, 2]) / K[0, 0] * dist, y0 - (u_hi - K[0, 2]) / K[0, 0] * dist
        z_top, z_bottom = z0 - (v_lo - K[1, 2]) / K[1, 1] * dist, z0 - (v_hi - K[1, 2]) / K[1, 1] * dist
        center = (1.0 + dist + 0.1, (y_left + y_right) / 2, (z_top + z_bottom) / 2)
        bid = w.add_box(center, size_m=(0.2, y_left - y_right, z_top - z_bottom))
        _, depth, mask = w.render(_level_camera(1.0, y0, z0, 0.0))
    vs, us = np.nonzero(mask == bid)
    assert (us.min(), us.max()) == (int(np.ceil(u_lo)), int(np.floor(u_hi)))
    assert (vs.min(), vs.max()) == (int(np.ceil(v_lo)), int(np.floor(v_hi)))
    assert len(us) == (us.max() - us.min() + 1) * (vs.max() - vs.min() + 1), "the face is a full rectangle"
    np.testing.assert_allclose(depth[vs, us], dist, atol=0.0011)
