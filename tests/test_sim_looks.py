"""The "looks" scene family: seeded, its seed sets fixed and disjoint from each other and the primitives family's,
and every object, however many colours and parts, one instance id in the rendered masks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.looks import LOOKS_HELDOUT_SEEDS, LOOKS_TUNING_SEEDS, make_looks_layout
from sim.scenarios import HELDOUT_SEEDS, TUNING_SEEDS


def test_seed_sets_are_disjoint() -> None:
    sets = [set(TUNING_SEEDS), set(HELDOUT_SEEDS), set(LOOKS_TUNING_SEEDS), set(LOOKS_HELDOUT_SEEDS)]
    assert sum(len(s) for s in sets) == len(set().union(*sets))


def test_layout_is_seeded_and_has_the_looks() -> None:
    a, b = make_looks_layout(LOOKS_TUNING_SEEDS[0]), make_looks_layout(LOOKS_TUNING_SEEDS[0])
    assert a == b
    assert a != make_looks_layout(LOOKS_TUNING_SEEDS[1])
    kinds = {o.kind for o in a.objects}
    assert {"table", "robot", "car", "shelf", "lamp", "rug"} <= kinds
    table = next(o for o in a.objects if o.kind == "table")
    assert len({p.rgb for p in table.parts}) >= 3, "a checkered top (two colours) on legs of a third"
    robot = next(o for o in a.objects if o.kind == "robot")
    assert len({p.rgb for p in robot.parts}) >= 2, "two-tone"


def test_each_object_is_one_instance_in_the_masks() -> None:
    pytest.importorskip("pybullet", reason="needs the [sim] extra")
    from sim.world import SimWorld

    seed = LOOKS_TUNING_SEEDS[0]
    with SimWorld(seed=seed, width=320, height=240, layout=make_looks_layout(seed)) as world:
        ids = {o.id for o in world.objects}
        assert len(ids) == len(world.layout.objects)
        table = next(o for o in world.objects if o.kind == "table")
        a = 0.3
        world.set_base_pose(table.xy[0] - 1.8 * math.cos(a), table.xy[1] - 1.8 * math.sin(a), a)
        rgb, _, mask = world.render()
        on_table = mask == table.id
        assert on_table.mean() > 0.01, "the view must show the table"
        assert len(np.unique(rgb[on_table].reshape(-1, 3) // 32, axis=0)) >= 2, "more than one colour, one id"
        assert set(np.unique(mask)) <= ids | {0}
