"""The link: SLCAN under load has no false write timeouts; a malformed SLCAN line is a bad frame and a link fault that
reset() clears; receive errors are logged rate-limited; feedback plausibility (CAN-FD and wrong-DLC frames, odometry
jumps, a stuck 0x211 rolling counter). The simulated firmware runs in its own process or thread."""

from __future__ import annotations

import logging
import threading
import time

import can
import pytest

from firmware_bridge.agilex import codec
from firmware_bridge.agilex.slcan import parse_line
from firmware_bridge.factory import open_base
from firmware_bridge.sim.agilex import AgilexSimFirmware
from tests.bridge_scenarios import scenarios
from tests.bridge_scenarios.load_scenarios import motions_under_load


def test_slcan_under_two_busy_threads_has_no_false_link_faults() -> None:
    out = motions_under_load(motions=16, busy_threads=2)
    assert out["false_link_faults"] == 0, out
    assert out["frames_tx"] > 100


def _slcan_rig():
    sim = AgilexSimFirmware(interface="slcan-pty").start()
    return sim, open_base("agilex", channel=sim.host_channel, interface="slcan", limits="test")


def test_malformed_slcan_line_aborts_then_reset_clears_it(caplog: pytest.LogCaptureFixture) -> None:
    sim, base = _slcan_rig()
    try:
        result = {}
        t = threading.Thread(target=lambda: result.setdefault("r", base.forward(1.0)))
        t.start()
        scenarios._wait_moving(sim)
        with caplog.at_level(logging.ERROR, logger="firmware_bridge"):
            for _ in range(100):
                sim._bus.send_raw(b"t31G8ZZ\r")  # hex id with a G: not a frame
                time.sleep(0.002)
            t.join(timeout=5)
        r = result["r"]
        assert r.reason == "link_down" and "malformed" in r.detail, r
        assert base.status().link.bad_frames >= 100
        errors = [rec for rec in caplog.records if rec.levelno >= logging.ERROR and "malformed" in rec.getMessage()]
        assert 1 <= len(errors) <= 3, len(errors)  # the 1st, 10th and 100th, not 100 lines
        time.sleep(0.1)
        base.reset()
        assert base.status().latched is None
        assert base.forward(0.1).ok
    finally:
        base.close()
        sim.stop()


def test_slcan_line_parser() -> None:
    msg = parse_line(b"t1118" + b"01F4FED400000000")
    assert msg.arbitration_id == 0x111 and bytes(msg.data).hex() == "01f4fed400000000" and not msg.is_fd
    assert parse_line(b"z") is None
    fd = parse_line(b"d3119" + b"00" * 12)
    assert fd.is_fd and len(fd.data) == 12
    for bad in (b"t31G8", b"t3118abc", b"tXYZ", b"t3119" + b"00" * 9, b"q123"):
        with pytest.raises(ValueError):
            parse_line(bad)


def test_implausible_feedback_is_counted_and_rejected() -> None:
    sim, base = scenarios.agilex_rig()
    try:
        time.sleep(0.1)
        before = base.pose()
        bad0 = base.status().link.bad_frames
        sim.send_raw(can.Message(arbitration_id=0x311, data=bytes(12), is_fd=True, is_extended_id=False))
        sim.send_raw(can.Message(arbitration_id=0x311, data=bytes(6), is_extended_id=False))
        sim.send_raw(codec.odometry(100.0, 100.0))  # a 100 m jump in one period
        time.sleep(0.1)
        link = base.status().link
        assert link.bad_frames - bad0 == 2 and link.implausible >= 1
        x, y, _, _ = base.pose()
        assert abs(x - before[0]) < 1e-3 and abs(y - before[1]) < 1e-3
        assert base.forward(0.2).ok and abs(sim.true_pose()[0] - 0.2) <= 0.005  # odometry still right afterwards
    finally:
        base.close()
        sim.stop()


def test_stuck_rolling_counter_is_stale_feedback() -> None:
    sim, base = scenarios.agilex_rig()
    stop = threading.Event()

    def frozen_firmware() -> None:  # the firmware's state machine hangs: same count, same odometry, forever
        while not stop.is_set():
            sim.send_raw(codec.system_state(0, codec.MODE_CAN, 25.0, 0, 42))
            sim.send_raw(codec.motion_state(0.0, 0.0))
            sim.send_raw(codec.odometry(0.0, 0.0))
            time.sleep(0.02)

    try:
        result = {}
        t = threading.Thread(target=lambda: result.setdefault("r", base.forward(1.0)))
        t.start()
        scenarios._wait_moving(sim)
        sim.pause_feedback(True)
        threading.Thread(target=frozen_firmware, daemon=True).start()
        t.join(timeout=5)
        assert result["r"].reason == "feedback_stale", result["r"]
        assert base.status().link.counter_errors >= 3
    finally:
        stop.set()
        base.close()
        sim.stop()
