"""Turns on a simulated base that is not ideal: its true track differs from the host's, turns slip, odometry and the
reported rate are noisy and feedback timing jitters. Shared by the heading tests and `bench.bridge`."""

from __future__ import annotations

import math
import os
import threading
import time

from firmware_bridge.factory import open_base
from firmware_bridge.limits import get_base_limits
from firmware_bridge.sim.agilex import AgilexSimFirmware
from tests.bridge_scenarios.scenarios import _ids


def turn_error(heading_source: str = "base_rate", angle_deg: float = 90.0, track_error: float = 0.2,
               slip: float = 0.15, seed: int = 0) -> dict:  # fmt: skip
    """Turn `angle_deg` once; the host's limits say track 0.5 m, the base's true track is (1 + track_error) x that.
    With `gyro`, a thread feeds the base's true body rate (plus noise) at 200 Hz as an IMU would."""
    limits = get_base_limits("test").with_(heading_source=heading_source)
    sim = AgilexSimFirmware(channel=f"heading-{os.getpid()}-{next(_ids)}", track_m=limits.track_m * (1 + track_error),
                            jitter_s=0.004, seed=seed).start()  # fmt: skip
    sim.set_slip(angular=slip)
    sim.set_noise(0.0005, rate_noise_radps=0.01)
    base = open_base("agilex", channel=sim.channel, interface="virtual", limits=limits)
    feeding = threading.Event()

    def imu() -> None:
        while not feeding.is_set():
            base.feed_gyro(time.monotonic(), sim.drive.body_rate_radps)
            time.sleep(0.005)

    try:
        if heading_source == "gyro":
            threading.Thread(target=imu, daemon=True).start()
            time.sleep(0.05)
        yaw0 = sim.true_pose()[2]
        result = base.turn(math.radians(angle_deg))
        time.sleep(0.1)
        true_deg = math.degrees(sim.true_pose()[2] - yaw0)
        return {"result": result, "true_deg": true_deg, "err_deg": abs(true_deg - angle_deg),
                "headings_deg": {k: math.degrees(v) for k, v in base.headings().items()}}
    finally:
        feeding.set()
        base.close()
        sim.stop()
