"""The gate's work made ahead on its worker thread (`Driver.prepare`, while the networks decide) decides as the work
made in the plan: the same plans, the same local map and observed floor, frame after frame. A frame whose plan never
comes (the policy said stop) changes no map; a map changed between the two is made again on the changed map."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from runtime.config.robot import load_robot_config
from runtime.loop.drive import Driver
from runtime.safety.gate import ObstacleGate
from runtime.sources import open_recording

FIXTURE = Path(__file__).parent / "data" / "static"
ACTIONS = [(0.0, 0.75), (0.6, 0.0), (-1.2, 0.75), (0.0, 0.5), (0.3, 0.25)]  # (turn rad, forward m)


@pytest.fixture(scope="module")
def frames() -> list:
    with open_recording(FIXTURE) as source:
        return [f for _, f in zip(range(16), source, strict=False)]


def _driver() -> Driver:
    robot = load_robot_config("sim")
    gate = ObstacleGate(robot.extrinsic.T_base_cam(), robot.body, robot.safety, step_m=0.25)
    driver = Driver(gate, None, None, lambda: None, lambda t: None)
    driver.observing = True  # as on a base without a lidar (a dry run keeps no observed floor)
    return driver


def _same_maps(a: Driver, b: Driver) -> None:
    np.testing.assert_array_equal(a.local_map._keys, b.local_map._keys)
    np.testing.assert_array_equal(a.local_map._seen_s, b.local_map._seen_s)
    np.testing.assert_array_equal(a.observed._keys, b.observed._keys)


def test_work_made_ahead_gives_the_plans_and_maps_of_work_made_in_the_plan(frames) -> None:
    ahead, inline = _driver(), _driver()
    shortened = 0
    try:
        for i, frame in enumerate(frames):
            ahead.prepare(frame)
            if i % 5 == 4:  # a stop: prepared, never planned; neither map may change
                continue
            turn, forward = ACTIONS[i % len(ACTIONS)]
            got, want = ahead.plan(turn, forward, frame), inline.plan(turn, forward, frame)
            assert got == want, f"frame {i}"
            assert ahead.ahead_cpu_s > 0 and inline.ahead_cpu_s == 0  # made on the worker / in the plan
            shortened += bool(want[2])
            _same_maps(ahead, inline)
    finally:
        ahead.close()
    assert len(inline.local_map) > 50 and len(inline.observed) > 100 and shortened  # the maps and the gate did work


def test_a_map_changed_after_the_work_was_made_is_made_again_on_it(frames) -> None:
    ahead, inline = _driver(), _driver()
    try:
        for d in (ahead, inline):
            d.plan(0.0, 0.5, frames[0])
        ahead.prepare(frames[2])
        stale = ahead._ahead[1].result()
        for d in (ahead, inline):  # e.g. a frame of the collision monitor's, placed meanwhile
            d.local_map.add(frames[1])
            d.observed.add(frames[1])
        assert not ahead.local_map.commit(stale.local_state) and not ahead.observed.commit(stale.observed_state)
        assert ahead.plan(0.6, 0.75, frames[2]) == inline.plan(0.6, 0.75, frames[2])
        _same_maps(ahead, inline)
    finally:
        ahead.close()


def test_the_workers_error_is_raised_by_the_plan_of_its_frame(frames) -> None:
    import copy

    driver = _driver()
    bad = copy.copy(frames[0])
    bad.K = None  # broken after its checks: the deprojection on the worker fails
    try:
        driver.prepare(bad)
        with pytest.raises(TypeError):
            driver.plan(0.0, 0.5, bad)
        assert len(driver.local_map) == 0  # nothing changed
        assert driver.plan(0.0, 0.5, frames[0])[1] >= 0  # and the next frame is gated as ever
    finally:
        driver.close()
