"""Limits are validated when built, also from a robot file: non-finite, physically absurd, or beyond what the wire
can encode is a clear error naming the key, raised before anything opens or moves. Gentle bring-up limits."""

from __future__ import annotations

import math

import pytest

from firmware_bridge.errors import BridgeConfigError
from firmware_bridge.factory import check_limits, open_base
from firmware_bridge.limits import BASE_LIMITS, gentle, get_base_limits
from runtime.config.robot import robot_config_from_dict
from runtime.errors import ConfigError


@pytest.mark.parametrize("key", ["max_linear_mps", "max_angular_radps", "feedback_stale_s", "track_m",
                                 "min_linear_mps", "timeout_margin_s"])  # fmt: skip
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, "fast", True])
def test_non_finite_or_non_numbers_name_the_key(key: str, value: object) -> None:
    with pytest.raises(BridgeConfigError, match=key):
        get_base_limits("test").with_(**{key: value})


def test_physically_absurd_speeds_are_refused() -> None:
    with pytest.raises(BridgeConfigError, match="max_linear_mps.*absurd"):
        get_base_limits("scout_mini").with_(max_linear_mps=3.5)
    with pytest.raises(BridgeConfigError, match="heading_source"):
        get_base_limits("scout_mini").with_(heading_source="compass")


def test_above_the_dbc_range_is_refused_before_anything_opens() -> None:
    too_fast = get_base_limits("scout_mini").with_(max_angular_radps=3.2)  # plausible, but 0x111 carries +-3 rad/s
    with pytest.raises(BridgeConfigError, match="max_angular_radps.*0x111"):
        check_limits("agilex", too_fast)
    with pytest.raises(BridgeConfigError, match="max_angular_radps"):
        open_base("agilex", channel="limits-never-opened", interface="virtual", limits=too_fast)
    assert check_limits("kobuki", get_base_limits("kobuki").with_(max_angular_radps=3.2)).max_angular_radps == 3.2


def test_robot_file_overrides_are_checked_at_load() -> None:
    for override, key in (({"max_linear_mps": 1.6}, "max_linear_mps"), ({"max_angular_radps": math.nan},
                          "max_angular_radps"), ({"track_m": 7.0}, "track_m")):  # fmt: skip
        with pytest.raises(ConfigError, match=rf"\[base\].*{key}"):
            robot_config_from_dict({"base": {"limits_preset": "scout_mini", "limits": override}})
    ok = robot_config_from_dict({"base": {"limits": {"max_linear_mps": 0.3, "heading_source": "wheels"}}})
    assert ok.base.base_limits().heading_source == "wheels"


def test_every_preset_is_encodable_and_cites_its_track() -> None:
    for name, limits in BASE_LIMITS.items():
        check_limits("kobuki" if name == "kobuki" else "agilex", limits)
        assert limits.track_source
    g = gentle(BASE_LIMITS["scout_mini"])
    assert g.max_linear_mps == 0.2 and g.max_angular_radps == 0.5 and g.max_distance_m == 1.0
    assert g.min_linear_mps < g.max_linear_mps and g.name == "scout_mini+gentle"
