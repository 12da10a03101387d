"""A speed cap during a running forward, read from the commands the simulated firmwares received: AgileX over a
virtual CAN bus and over SLCAN on a pty, Kobuki over a pty."""

from __future__ import annotations

import itertools
import math
import threading
import time

import pytest

from firmware_bridge.errors import BridgeError
from firmware_bridge.factory import open_base
from firmware_bridge.limits import get_base_limits
from firmware_bridge.sim.agilex import AgilexSimFirmware
from firmware_bridge.sim.kobuki import KobukiSimFirmware

_ids = itertools.count()
LIMITS = get_base_limits("test")  # 0.5 m/s, 1.0 m/s^2
CAP_MPS = 0.25


@pytest.fixture(params=["agilex-virtual", "agilex-slcan", "kobuki"])
def rig(request):
    if request.param == "kobuki":
        sim = KobukiSimFirmware().start()
        base = open_base("kobuki", channel=sim.port, limits="test")
    else:
        interface = "virtual" if request.param == "agilex-virtual" else "slcan-pty"
        sim = AgilexSimFirmware(channel=f"cap-{next(_ids)}", interface=interface, track_m=0.5).start()
        base = open_base("agilex", channel=sim.host_channel, interface=sim.host_interface, limits="test")
    yield sim, base
    base.close()
    sim.stop()


def _wait_for(predicate, timeout_s: float = 3.0) -> float:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)
    return time.monotonic()


def _fastest(sim) -> float:
    return max((abs(c[1]) for c in list(sim.commands)), default=0.0)


def test_cap_lowers_a_running_forward_by_the_next_tick_and_lifting_it_speeds_up_again(rig) -> None:
    sim, base = rig
    out = {}
    mover = threading.Thread(target=lambda: out.setdefault("r", base.forward(1.2)))
    mover.start()
    _wait_for(lambda: _fastest(sim) > 0.45)  # cruising near the 0.5 m/s limit
    t_cap = time.monotonic()
    assert base.set_speed_cap(CAP_MPS) == CAP_MPS
    time.sleep(0.6)
    t_lift = time.monotonic()
    base.set_speed_cap(None)
    mover.join(timeout=10)
    result = out["r"]
    assert result.ok and result.reason == "done", result
    assert abs(sim.true_pose()[0] - 1.2) < 0.01  # the capped motion still ends where asked
    bound_s = t_cap + LIMITS.control_period_s + 0.03  # one control tick, plus the wire
    capped = [v for t, v, _ in list(sim.commands) if bound_s < t < t_lift]
    assert len(capped) >= 10 and max(abs(v) for v in capped) <= CAP_MPS + 1e-3, capped[:5]
    after = [v for t, v, _ in list(sim.commands) if t > t_lift]
    assert max(abs(v) for v in after) > CAP_MPS + 0.05  # raised again once clear
    steps = [b - a for a, b in itertools.pairwise(after)]
    assert max(steps) <= LIMITS.max_linear_accel_mps2 * 0.05 + 1e-3  # the ramp back up keeps the acceleration limit
    assert base.capped_ticks > 0


def test_stop_under_a_cap_still_latches_and_the_cap_never_raises_a_speed(rig) -> None:
    sim, base = rig
    base.set_speed_cap(5.0)  # above the limits: clipped to them, never a way to go faster
    assert base.speed_cap_mps == LIMITS.max_linear_mps
    base.set_speed_cap(CAP_MPS)
    out = {}
    mover = threading.Thread(target=lambda: out.setdefault("r", base.forward(1.0)))
    mover.start()
    _wait_for(lambda: _fastest(sim) > CAP_MPS - 0.01)
    assert _fastest(sim) <= CAP_MPS + 1e-3
    base.stop()
    mover.join(timeout=5)
    assert out["r"].reason == "stopped"
    _wait_for(lambda: sim.true_velocity() == (0.0, 0.0))
    assert base.forward(0.1).reason == "latched"
    base.reset()
    assert base.forward(0.1).ok


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf, "fast", True])
def test_bad_speed_caps_are_refused(bad) -> None:
    sim = AgilexSimFirmware(channel=f"cap-{next(_ids)}").start()
    try:
        with open_base("agilex", channel=sim.channel, interface="virtual", limits="test") as base:
            with pytest.raises(BridgeError, match="a speed cap must be a number of m/s >= 0 or None"):
                base.set_speed_cap(bad)
            assert base.speed_cap_mps is None
    finally:
        sim.stop()
