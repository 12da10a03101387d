"""Freeze detection: the host process stopped (SIGSTOP) mid-motion and continued never drives again before reset();
a feedback-arrival gap beyond the staleness bound latches `host_stalled` too."""

from __future__ import annotations

import time

from tests.bridge_scenarios import scenarios
from tests.bridge_scenarios.freeze_scenarios import freeze_resume


def test_frozen_host_never_resumes_driving_until_reset() -> None:
    out = freeze_resume(freezes=3, freeze_s=1.0)
    for rec in out["records"]:
        assert rec["reason"] == "host_stalled", rec
        assert "host froze" in rec["detail"]
        assert rec["stopped_by_base_timeout"]  # during the freeze the base's own 500 ms timeout stopped it
        assert not rec["moved"] and not rec["resent_nonzero"], rec
        assert rec["reset_ok"]  # and after reset() the next forward runs (the loop goes on)
    assert out["moved"] == 0


def test_feedback_arrival_gap_latches_host_stalled() -> None:
    sim, base = scenarios.agilex_rig()
    try:
        base.drive(0.2, 0.0)
        time.sleep(0.2)
        base._note_arrival(time.monotonic() - 0.5)  # as if the receive thread had been frozen for 0.5 s
        time.sleep(0.15)
        st = base.status()
        assert st.latched == "host_stalled" and "feedback arrived after" in st.latch_detail
        assert base.last_command == (0.0, 0.0) and sim.true_velocity() == (0.0, 0.0)
        base.reset()
        base.drive(0.1, 0.0)  # idle gaps (no motion) never latch; after reset() it drives again
        time.sleep(0.1)
        assert base.status().latched is None
    finally:
        base.close()
        sim.stop()


def test_frozen_firmware_process_latches_stale_and_the_base_stays_put() -> None:
    from tests.bridge_scenarios.freeze_scenarios import sim_freeze

    out = sim_freeze(freeze_s=0.6)
    assert out["result"].reason == "feedback_stale" and out["latched"] == "feedback_stale", out
    assert out["moved_after_m"] == 0.0 and out["linear_mps"] == 0.0, out
