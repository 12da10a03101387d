"""The RPLidar driver against the simulated lidar on a real pty: protocol, bearings, bad bytes, a lidar that stops
spinning, a pulled cable, a bad health report, a port with no lidar, and the `[lidar]` section's validation."""

from __future__ import annotations

import math
import os
import time
import tty

import numpy as np
import pytest

from runtime.config.lidar import LidarConfig
from runtime.config.robot import robot_config_from_dict
from runtime.errors import ConfigError
from runtime.sensors.lidar import LidarError, LidarStale, LidarTimeout, RPLidar
from runtime.sensors.lidar.points import LidarFeed, scan_points_base
from runtime.sensors.lidar.protocol import ScanParser
from sim.lidar_pty import SimRPLidar, node_bytes


def wall(distance_m: float = 2.0):
    return lambda angles: np.full(np.shape(angles), distance_m)


def test_node_bytes_follow_the_vendor_layout_and_parse_back() -> None:
    # 90.00 deg clockwise = angle_q6 5760 = 0x1680; 1.000 m = distance_q2 4000 = 0x0FA0; quality 47, start flag
    assert node_bytes(90.0, 1.0, 47, True) == bytes([0xBD, 0x01, 0x2D, 0xA0, 0x0F])
    assert node_bytes(90.0, 1.0, 47, False)[0] == 0xBE  # !S set, S clear
    rev = [node_bytes(float(a), 1.5, 47, a == 0) for a in range(360)]
    parser = ScanParser()
    assert parser.feed(b"".join(rev)) == []  # a revolution ends at the next one's start node
    ((angles, ranges, quality),) = parser.feed(b"".join(rev[:2]))
    assert len(ranges) == 360 and np.allclose(ranges, 1.5) and set(quality) == {47}
    assert math.isclose(angles[90], -math.pi / 2)  # 90 deg clockwise is -90 deg in REP 103
    assert parser.bad_bytes == 0


def test_a_partial_revolution_is_not_handed_out_as_a_scan() -> None:
    parser = ScanParser()
    half = [node_bytes(float(a), 1.0, 47, a == 0) for a in range(180)]
    full = [node_bytes(float(a), 1.0, 47, a == 0) for a in range(360)]
    out = parser.feed(b"".join(half + full + full[:2]))  # the motor stalled half way round, then came back
    assert [len(r[1]) for r in out] == [360] and parser.partial_scans == 1


def test_scans_arrive_with_bearings_counter_clockwise_and_dropouts_as_zero() -> None:
    def left_near(angles):  # an object 1 m away on the lidar's left (+90 deg counter-clockwise), 3 m elsewhere
        deg = np.degrees(angles) % 360
        return np.where(np.abs(deg - 90) < 10, 1.0, 3.0)

    with SimRPLidar(left_near, rate_hz=10, noise_m=0.005, dropout=0.1) as sim, RPLidar(sim.port) as lidar:
        assert lidar.health == ("good", 0) and lidar.info.serial == sim_serial()
        t0 = time.monotonic()
        scans = [lidar.read(1.0) for _ in range(4)]
        rate_hz = 3 / (scans[-1].stamp_s - scans[0].stamp_s)
        assert 6.0 < rate_hz < 14.0, rate_hz
        assert scans[-1].stamp_s - t0 < 1.0
        scan = scans[-1]
        assert len(scan) == 360
        lost = float(np.mean(scan.ranges_m == 0))
        assert 0.03 < lost < 0.2, lost
        mount = LidarConfig(port=sim.port, xyz_m=(0.1, 0.0, 0.2))
        pts = scan_points_base(scan, mount)
        near = pts[np.hypot(pts[:, 0] - 0.1, pts[:, 1]) < 1.5]
        assert len(near) >= 10 and np.all(near[:, 1] > 0.9), near[:5]  # on the left (+y), not the right
        assert np.allclose(pts[:, 2], 0.2)


def sim_serial() -> str:
    return bytes(range(0x10, 0x20)).hex().upper()


def test_bad_bytes_are_skipped_and_scans_go_on() -> None:
    with SimRPLidar(wall(2.0), noise_m=0.0, dropout=0.0) as sim, RPLidar(sim.port) as lidar:
        lidar.read(1.0)
        for k in range(6):
            sim.send_raw(b"\x00\x13\xff\x77\xa5\x5a" + os.urandom(7 * (k + 1)))
            time.sleep(0.03)
        # A garbage node that passes the standard mode's two check bits lands in the scan being built, as it would on a
        # real link: the driver cannot tell it from a measurement. What it must do is resynchronise, so the scans
        # that end well after the burst are clean (two revolutions of slack for a driver thread that lags the sim).
        time.sleep(0.1)
        lidar.read(1.0)
        lidar.read(1.0)
        for _ in range(3):
            scan = lidar.read(1.0)
            assert len(scan) >= 355 and np.allclose(scan.ranges_m, 2.0, atol=0.002)
        assert lidar.bad_bytes > 0


def test_a_lidar_that_stops_spinning_reads_as_stale_then_recovers() -> None:
    with SimRPLidar(wall(), rate_hz=10) as sim, RPLidar(sim.port) as lidar:
        lidar.read(1.0)
        sim.spinning = False
        time.sleep(0.35)
        with pytest.raises(LidarStale, match="stopped spinning or sending"):
            lidar.read_latest(0.3)
        with pytest.raises(LidarTimeout, match="is it spinning"):
            lidar.read(0.2)
        sim.spinning = True
        assert len(lidar.read(1.0)) >= 355  # the stalled half revolution is not handed out
        assert lidar.read_latest(0.3) is not None


def test_a_pulled_cable_latches_a_clear_error() -> None:
    sim = SimRPLidar(wall()).start()
    lidar = RPLidar(sim.port).start()
    try:
        lidar.read(1.0)
        sim.disconnect()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            try:
                lidar.read_latest(5.0)
            except LidarError as exc:
                assert "disconnected" in str(exc) and "check the cable" in str(exc)
                break
            time.sleep(0.02)
        else:
            pytest.fail("no error after the pty closed")
        with pytest.raises(LidarError, match="disconnected"):
            LidarFeed(lidar, LidarConfig(port=sim.port)).latest()
    finally:
        lidar.close()  # closing after the fault does not raise
        sim.stop()


def test_health_error_refuses_to_start() -> None:
    with SimRPLidar(wall()) as sim:
        sim.health = (2, 0x8001)
        with pytest.raises(LidarError, match=r"health 'error' \(code 0x8001\); power cycle"):
            RPLidar(sim.port).start()
        assert 0x20 not in sim.requests  # never told to scan


def test_a_port_without_a_lidar_and_a_missing_port_are_clear_errors(tmp_path) -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    try:
        with pytest.raises(LidarTimeout, match=r"no answer .* baud rate \(115200\)"):
            RPLidar(os.ttyname(slave), timeout_s=0.3).start()
    finally:
        os.close(master)
        os.close(slave)
    with pytest.raises(LidarError, match=r"cannot open .* check \[lidar\] port"):
        RPLidar(str(tmp_path / "ttyUSB9")).start()
    with pytest.raises(LidarError, match=r"\[lidar\] model must be one of"):
        RPLidar("/dev/null", model="s2")


def test_lidar_section_of_the_robot_file() -> None:
    robot = robot_config_from_dict({"lidar": {"port": "/dev/ttyUSB0", "xyz_m": [0.05, 0, 0.25],
                                              "rpy_rad": [0, 0, math.pi], "hidden_sectors_deg": [[170, -170]]}})
    lidar = robot.lidar
    assert lidar.enabled and lidar.height_m == 0.25 and lidar.hidden_sectors_deg == ((170.0, -170.0),)
    assert lidar.hidden(np.radians([175.0, -175.0, 0.0, 90.0])).tolist() == [True, True, False, False]
    assert np.allclose(lidar.T_base_lidar()[:3, 0], [-1, 0, 0])  # yawed 180 deg: its x points backwards
    assert not robot_config_from_dict({}).lidar.enabled


@pytest.mark.parametrize("section, message", [
    ({"model": "s2"}, r"model must be one of \['a1', 'a2'\]"),
    ({"rpy_rad": [0.2, 0, 0]}, r"within 5 degrees of level"),
    ({"xyz_m": [0, 0, 0]}, r"xyz_m\[2\] must be a number in \[0.02, 3.0\] m"),
    ({"range_min_m": 2.0, "range_max_m": 1.0}, r"range_max_m \(1.0\) must be > range_min_m"),
    ({"hidden_sectors_deg": [[10, 350]]}, r"at most 270 degrees"),
    ({"hidden_sectors_deg": [[10]]}, r"hidden_sectors_deg\[0\] must be"),
    ({"max_age_s": 10}, r"max_age_s must be a number in \[0.05, 2.0\] s"),
    ({"spin": True}, r"\[lidar\] has unknown key\(s\) \['spin'\]"),
])
def test_bad_lidar_section_names_the_key(section, message) -> None:
    with pytest.raises(ConfigError, match=message):
        robot_config_from_dict({"lidar": {"port": "/dev/ttyUSB0", **section}}, where="robot.toml")
