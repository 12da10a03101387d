"""Action parsing with the reference's rules (dynam3d-reference.md §7.5, §12 items 1-3) and the step limit."""

from __future__ import annotations

import math

import pytest

from runtime.errors import ConfigError
from runtime.policy.actions import (
    ActionParseError,
    apply_step_limit,
    is_grammatical,
    normalize_angle,
    parse_action,
    try_parse_action,
)


@pytest.mark.parametrize(
    "text, turn_deg, forward_m",
    [
        ("turn left 2 steps, move 3 steps.", 30.0, 0.75),
        ("turn right 1 steps, move 12 steps.", -15.0, 3.0),
        ("turn left 3 steps, move 1 steps.", 45.0, 0.25),
        ("turn left 0 steps, move 4 steps.", 0.0, 1.0),
        # 4 steps or more: capped at 60 degrees and the move is ignored (POL:488,496,498-503)
        ("turn left 4 steps, move 5 steps.", 60.0, 0.0),
        ("turn right 9 steps, move 5 steps.", -60.0, 0.0),
        # §12 item 3: negative N is not clamped
        ("turn left -2 steps, move 1 steps.", -30.0, 0.25),
        # no upper clamp on the move
        ("turn right 2 steps, move 40 steps.", -30.0, 10.0),
    ],
)
def test_turn_and_move(text: str, turn_deg: float, forward_m: float) -> None:
    a = parse_action(text)
    assert not a.stop
    assert math.isclose(a.turn_rad, math.radians(turn_deg), abs_tol=1e-12)
    assert math.isclose(a.forward_m, forward_m)
    assert -math.pi < a.turn_rad <= math.pi


@pytest.mark.parametrize(
    "text",
    ["stop.", "stop", "I will stop here", "error.", "turn left 0 steps, move 0 steps.", "", "garbage text"],
)
def test_stop_cases(text: str) -> None:
    assert parse_action(text).stop


def test_right_zero_is_no_motion_but_not_stop() -> None:
    # the reference returns (2*pi, 0), so its zero rule does not fire; the angle must reach the base as 0, not 2*pi
    a = parse_action("turn right 0 steps, move 0 steps.")
    assert not a.stop
    assert a.turn_rad == 0.0 and a.forward_m == 0.0


def test_missing_steps_comma_stops() -> None:
    assert parse_action("turn left 2 steps").stop


@pytest.mark.parametrize(
    "text",
    [
        "turn left 2 steps, move 3 steps",  # §12 item 2: no final "steps." -> int() of "3 step" raises
        "Turn Left 2 steps, move 3 steps.",  # §12 item 1: case-sensitive, "move" without left/right raises
        "turn left x steps, move 3 steps.",
    ],
)
def test_reference_raises(text: str) -> None:
    with pytest.raises(ActionParseError):
        parse_action(text)
    a = try_parse_action(text)
    assert a.stop and "unparsable" in a.reason


def test_forward_steps_round_like_the_simulator() -> None:
    assert parse_action("turn left 1 steps, move 3 steps.").forward_steps == 3


@pytest.mark.parametrize(
    "angle, expected",
    [(2 * math.pi, 0.0), (math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi / 2, -math.pi / 2), (0.5, 0.5),
     (-7.0, -7.0 + 2 * math.pi)],
)
def test_normalize_angle(angle: float, expected: float) -> None:
    assert math.isclose(normalize_angle(angle), expected, abs_tol=1e-12)


def test_step_limit() -> None:
    move = parse_action("turn left 1 steps, move 2 steps.")
    assert not apply_step_limit(move, 48).stop
    limited = apply_step_limit(move, 49)  # the 50th action of an episode is STOP (TRN:704-712)
    assert limited.stop and "step limit" in limited.reason
    assert apply_step_limit(move, 4, step_limit=5).stop
    with pytest.raises(ConfigError, match="step_limit"):
        apply_step_limit(move, 0, step_limit=0)


def test_grammatical() -> None:
    assert is_grammatical("stop.")
    assert is_grammatical("turn right 12 steps, move 1 steps.")
    assert not is_grammatical("turn right 12 steps, move 1 steps")
    assert not is_grammatical("stop. and more")
    assert not is_grammatical("regularly fus)")


def test_cut_at_end_like_the_reference() -> None:
    from runtime.policy.policy import cut_at_end

    assert cut_at_end("stop.<|end|>junk", "<|end|>") == "stop."
    assert cut_at_end("turn left 1 steps, move 2 steps.", "<|end|>") == "turn left 1 steps, move 2 steps"  # find -1


def test_watchdog_fires_only_past_its_bound() -> None:
    import time

    from runtime.policy.watchdog import StallWatchdog

    calls: list[float] = []
    with StallWatchdog(0.02, calls.append) as wd:
        time.sleep(0.1)
    assert wd.stalled.is_set() and len(calls) == 1 and calls[0] >= 0.02
    with StallWatchdog(5.0, calls.append) as wd:
        pass
    assert not wd.stalled.is_set() and len(calls) == 1
    with pytest.raises(ConfigError, match="stall bound"):
        StallWatchdog(0.0)
