"""Heading from the base's own rate (AgileX 0x221) or a gyro closes a 90 degree turn within 1 degree on a base that
slips 15 % and whose true track is 20 % wider than the host believes; wheel differencing, the fallback, does not."""

from __future__ import annotations

import pytest

from tests.bridge_scenarios.heading_scenarios import turn_error


@pytest.mark.parametrize("source", ["base_rate", "gyro"])
def test_turn_closes_on_the_measured_rate_despite_slip_and_unknown_track(source: str) -> None:
    out = turn_error(source, 90.0, track_error=0.2, slip=0.15)
    assert out["result"].ok, out["result"]
    assert out["err_deg"] <= 1.0, out


def test_wheel_differencing_fallback_is_fooled_by_slip_and_track() -> None:
    out = turn_error("wheels", 90.0, track_error=0.2, slip=0.15)
    assert out["result"].ok  # the host believes it turned 90 degrees ...
    assert out["err_deg"] > 10.0, out  # ... the base turned about 90 / 1.2 x 0.85 = 64 degrees


def test_ideal_base_agrees_on_every_source() -> None:
    out = turn_error("wheels", -45.0, track_error=0.0, slip=0.0)
    assert out["err_deg"] <= 1.0, out
    h = out["headings_deg"]
    assert abs(h["base_rate"] - h["wheels"]) <= 1.5, h
