"""The guarded control thread: an exception in a tick sends zero and latches `internal`; a dead loop or an endless
wait ends the caller's wait; a stop landing anywhere (admission, a signal handler, during reset()) wins, and no
non-zero command decided before a stop reaches the wire. Real simulated firmwares on virtual CAN and a pty."""

from __future__ import annotations

import os
import signal
import threading
import time

import pytest

from firmware_bridge.errors import ResetRefused
from tests.bridge_scenarios import guard_scenarios, scenarios


@pytest.mark.parametrize("backend", ["agilex", "kobuki"])
def test_exception_in_a_tick_sends_zero_and_latches_internal(backend: str) -> None:
    out = guard_scenarios.tick_exception(backend)
    r = out["result"]
    assert not r.ok and r.reason == "internal" and "InjectedFault" in r.detail, r
    assert out["zero_ms"] <= 100, out
    assert out["nonzero_after"] == 0 and out["true_velocity"] == (0.0, 0.0)
    assert out["latched"] == "internal" and out["thread_alive"]


@pytest.mark.parametrize("backend", ["agilex", "kobuki"])
@pytest.mark.parametrize("how", ["stop", "request_stop"])
def test_stop_during_admission_moves_nothing(backend: str, how: str) -> None:
    out = guard_scenarios.stop_during_admission(backend, how)
    assert out["fired"]
    assert not out["result"].ok and out["result"].reason == "stopped", out["result"]
    assert out["nonzero_after"] == 0 and out["moved_m"] == 0.0
    assert out["latched"] == "stopped"


def test_signal_handler_only_requests_and_the_loop_stops() -> None:
    sim, base = scenarios.agilex_rig()
    previous = signal.signal(signal.SIGUSR1, lambda *_: base.request_stop())
    try:
        threading.Timer(0.6, lambda: os.kill(os.getpid(), signal.SIGUSR1)).start()
        r = base.forward(1.5)  # the main thread waits here; the handler runs in it
        assert r.reason == "stopped" and not r.ok and 0.05 < r.achieved < 1.0
        time.sleep(0.2)
        assert sim.true_velocity() == (0.0, 0.0)
        assert base.forward(0.1).reason == "latched"
        base.reset()
        assert base.forward(0.1).ok
    finally:
        signal.signal(signal.SIGUSR1, previous)
        base.close()
        sim.stop()


def test_a_command_decided_before_stop_never_follows_it() -> None:
    sim, base = scenarios.agilex_rig()
    try:
        base.drive(0.2, 0.0)
        time.sleep(0.2)
        decided_seq = base._stops  # what a tick captured just before the stop
        base.stop()
        # the firmware stamps a command when it receives it: let what was sent before the stop arrive first (a loaded
        # machine delays the sim's reader thread), so every command stamped after t_stop was sent after the stop
        time.sleep(0.1)
        t_stop = time.monotonic()
        assert base._send(0.2, 0.0, seq=decided_seq, tick_s=time.monotonic())  # the late send goes out as zero
        base.reset()
        assert base._send(0.2, 0.0, seq=decided_seq, tick_s=time.monotonic())  # still stale after reset()
        time.sleep(0.1)
        late = [c for c in sim.commands if c[0] > t_stop]
        assert late and all(v == 0.0 and w == 0.0 for _, v, w in late)
    finally:
        base.close()
        sim.stop()


def test_stop_during_reset_is_not_lost() -> None:
    sim, base = scenarios.agilex_rig()
    try:
        base.stop()
        original = base._clear_errors

        def clear_then_signal() -> None:
            original()
            base.request_stop()  # a signal handler firing while reset() holds the wire lock

        base._clear_errors = clear_then_signal
        with pytest.raises(ResetRefused, match="during reset"):
            base.reset()
        assert base.status().latched == "stopped" and base.forward(0.1).reason == "latched"
        base._clear_errors = original
        base.reset()
        assert base.forward(0.1).ok
    finally:
        base.close()
        sim.stop()


def test_dead_control_thread_ends_the_callers_wait_with_internal() -> None:
    sim, base = scenarios.kobuki_rig()
    try:
        threading.Timer(0.5, lambda: setattr(base, "_running", False)).start()  # the loop exits under the caller
        r = base.forward(1.5)
        assert r.reason == "internal" and "control thread died" in r.detail
        time.sleep(0.1)
        assert sim.commands[-1][1:] == (0.0, 0.0)  # the caller sent the zero itself (Kobuki has no timeout)
    finally:
        base._running = True
        base.close()
        sim.stop()


def test_drive_refuses_non_finite_and_reports_clamps_right_after_start() -> None:
    sim, base = scenarios.agilex_rig()
    try:
        v, w = base.drive(5.0, 0.0)  # right after open: no "no feedback received yet"
        assert (v, w) == (base.limits.max_linear_mps, 0.0)
        st = base.status()
        assert st.clamps == 1 and "5.000" in st.last_clamp and st.latched is None
        base.stop()
        base.reset()
        with pytest.raises(Exception, match="finite"):
            base.drive(float("nan"), 0.3)
        assert base.status().latched is None
    finally:
        base.close()
        sim.stop()
