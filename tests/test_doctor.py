"""`dynam3d doctor` on this machine: what it has (the CPU provider, a python-can virtual bus, a pty as the serial
port, a build) is ok; what it lacks (a RealSense, udev rules, can0, CUDA) is a clear "not found" line and exit 1."""

from __future__ import annotations

import os

from runtime.config.robot import ROBOTS_DIR
from runtime.doctor.checks import can_interface, parse_bitrate
from tests.test_loop_cli import _cli


def test_the_parts_this_machine_has_are_ok() -> None:
    out = _cli("doctor", "--robot", "sim", "--build", "build/test-cache/tiny-fp32", "--only",
               "python,packages,providers,base,build", timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "ok   provider CPUExecutionProvider: a session loads and runs" in out.stdout
    assert "ok   CAN dynam3d-sim: python-can virtual bus" in out.stdout
    assert "ok   build build/test-cache/tiny-fp32: verified" in out.stdout
    assert "onnxruntime" in out.stdout and "numpy" in out.stdout and "0 failed" in out.stdout


def test_missing_hardware_is_a_not_found_line_and_exit_1() -> None:
    out = _cli("doctor", "--robot", "scout_mini_d435i", "--providers", "cpu,cuda", timeout=120)
    assert out.returncode == 1
    lines = out.stdout.splitlines()
    camera = next(x for x in lines if " camera" in x)
    assert camera.startswith("FAIL") and ("not found" in camera or "pyrealsense2" in camera)
    assert any(x.startswith("FAIL udev rules: no RealSense udev rules found") for x in lines)
    assert any(x.startswith("FAIL CAN can0: interface not found") and "bitrate 500000" in x for x in lines)
    assert any(x.startswith("FAIL provider CUDAExecutionProvider") for x in lines)


def test_a_pty_is_an_accessible_serial_port(tmp_path) -> None:
    master, slave = os.openpty()
    try:
        robot = tmp_path / "kobuki.toml"
        robot.write_text((ROBOTS_DIR / "kobuki.toml").read_text().replace("/dev/kobuki", os.ttyname(slave)))
        out = _cli("doctor", "--robot", str(robot), "--only", "base", timeout=60)
        assert out.returncode == 0, out.stdout
        assert f"ok   serial {os.ttyname(slave)}: present, readable and writable" in out.stdout
        gone = tmp_path / "gone.toml"
        gone.write_text((ROBOTS_DIR / "kobuki.toml").read_text().replace("/dev/kobuki", str(tmp_path / "ttyNONE")))
        out = _cli("doctor", "--robot", str(gone), "--only", "base", timeout=60)
        assert out.returncode == 1 and "ttyNONE: not found" in out.stdout
    finally:
        os.close(master)
        os.close(slave)


def test_can_interface_down_or_at_the_wrong_bitrate(tmp_path) -> None:
    # no SocketCAN here (no vcan module): a sysfs folder stands in for /sys/class/net/can0
    node = tmp_path / "can0"
    node.mkdir()
    (node / "operstate").write_text("down\n")
    (node / "flags").write_text("0x80\n")
    (down,) = [c for c in can_interface("can0", "socketcan", sys_net=tmp_path, bitrate=500000) if c.name == "CAN can0"]
    assert not down.ok and "ip link set can0 up" in down.detail
    (node / "operstate").write_text("unknown\n")
    (node / "flags").write_text("0x10081\n")  # IFF_UP: a CAN link without a peer says operstate unknown
    up, rate = can_interface("can0", "socketcan", sys_net=tmp_path, bitrate=250000)
    assert up.ok and not rate.ok and "250000" in rate.detail and "bitrate 500000" in rate.detail


def test_bitrate_is_read_from_ip_details() -> None:
    text = '[{"ifname":"can0","linkinfo":{"info_kind":"can","info_data":{"bittiming":{"bitrate":500000}}}}]'
    assert parse_bitrate(text) == 500000
    assert parse_bitrate('[{"ifname":"vcan0","linkinfo":{"info_kind":"vcan"}}]') is None


def test_unknown_provider_or_check_is_a_usage_error() -> None:
    out = _cli("doctor", "--providers", "gpu", timeout=60)
    assert out.returncode == 2 and "--providers" in out.stderr and "cuda" in out.stderr
    out = _cli("doctor", "--only", "wifi", timeout=60)
    assert out.returncode == 2 and "--only" in out.stderr
