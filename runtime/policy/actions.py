"""`Action` and the reference's action parser (dynam3d-reference.md §7.5 and §12 items 1-3).

The VLM answers with text such as "turn left 2 steps, move 3 steps." or "stop."; this module turns that text into a
typed motion command with the reference's rules: 15 degrees and 0.25 m per step, turns capped at 4 steps, the move
ignored when the turn is 4 steps or more, STOP when both are zero. Unlike the reference, every angle is normalised to
(-pi, pi] so a base never spins a full circle for "turn right 0 steps" (§12 item 3).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from runtime.errors import ConfigError, Dynam3DError

TURN_STEP_RAD = math.radians(15.0)
MOVE_STEP_M = 0.25
MAX_TURN_STEPS = 4  # POL:488,496: min(4, N); 4 or more steps also drops the move (POL:498-503)
DEFAULT_STEP_LIMIT = 50  # iter_train.yaml:41 max actions per episode; the trainer stops at step 49 (TRN:704-712)

_STRICT = re.compile(r"stop\.|turn (left|right) (\d+) steps, move (\d+) steps\.")


class ActionParseError(Dynam3DError):
    """The text is one the reference parser raises on (it has "move" but no readable number)."""


def normalize_angle(angle_rad: float) -> float:
    """Map an angle to (-pi, pi], so 2*pi (a no-op turn in the simulator) becomes 0 on a real base."""
    a = math.fmod(angle_rad, 2.0 * math.pi)
    if a <= -math.pi:
        a += 2.0 * math.pi
    elif a > math.pi:
        a -= 2.0 * math.pi
    return 0.0 if a == 0.0 else a  # no negative zero


@dataclass(frozen=True)
class Action:
    """One decision: rotate by `turn_rad` (CCW positive, in (-pi, pi]) then drive `forward_m`, or stop.

    `turn_steps`/`move_steps` are the step counts as read from the text (before the 4-step cap and the
    move-ignored rule), kept for logs; `text` is the generated text the action came from.
    """

    stop: bool
    turn_rad: float = 0.0
    forward_m: float = 0.0
    turn_steps: int = 0
    move_steps: int = 0
    text: str = ""
    reason: str = ""  # why a STOP was chosen when the text was not "stop." (zero motion, step limit, ...)

    @staticmethod
    def make_stop(text: str = "", reason: str = "") -> Action:
        """A STOP action."""
        return Action(stop=True, text=text, reason=reason)

    @property
    def forward_steps(self) -> int:
        """Number of 0.25 m forward steps the simulator executes: int(d // 0.25), a tiny positive d gives one."""
        if self.forward_m <= 0.0:
            return 0
        return max(1, int(self.forward_m // MOVE_STEP_M))

    def describe(self) -> str:
        """Short human-readable form for logs and the demo's per-step line."""
        if self.stop:
            return "stop" + (f" ({self.reason})" if self.reason else "")
        return f"turn {math.degrees(self.turn_rad):+.0f} deg, forward {self.forward_m:.2f} m"


def _int_between(text: str, start_word: str, end_word: str) -> int | None:
    """int(text[after start_word : first end_word]) as the reference slices it; None if unreadable."""
    start = text.find(start_word) + len(start_word)
    end = text.find(end_word)
    field = text[start:end] if end >= 0 else text[start:-1]  # §12 item 2: find() == -1 slices to [:-1]
    try:
        return int(field.strip())
    except ValueError:
        return None


def parse_action(text: str) -> Action:
    """Parse generated text with the reference rules (POL:472-506, as corrected in §12) into an `Action`.

    Case-sensitive like the reference. Raises `ActionParseError` where the reference raises (a "move" with no
    readable step count, or "move" without "left"/"right"); `try_parse_action` turns that into STOP.
    """
    if "stop" in text or "error" in text:
        return Action.make_stop(text)
    turn_steps = 0
    angle = 0.0
    if "left" in text or "right" in text:
        word = "left" if "left" in text else "right"
        if "steps," not in text:
            return Action.make_stop(text, reason=f'no "steps," after "{word}"')
        n = _int_between(text, word, "steps,")
        if n is None:
            raise ActionParseError(f"cannot read the turn steps of {text!r}")
        turn_steps = n
        deg = min(MAX_TURN_STEPS, n) * TURN_STEP_RAD
        angle = deg if word == "left" else 2.0 * math.pi - deg
    elif "move" in text:
        # §12 item 1: the reference raises UnboundLocalError here (N is read before it is assigned)
        raise ActionParseError(f'{text!r} has "move" but neither "left" nor "right"')
    move_steps = 0
    distance = 0.0
    if "move" in text and turn_steps < MAX_TURN_STEPS:
        m = _int_between(text, "move", "steps.")
        if m is None:
            raise ActionParseError(f"cannot read the move steps of {text!r}")
        move_steps = m
        distance = m * MOVE_STEP_M
    # the reference's zero rule compares the raw angle: "turn right 0 steps" gives 2*pi and does not stop (§12 item 3)
    if angle == 0.0 and distance == 0.0:
        return Action(stop=True, turn_steps=turn_steps, move_steps=move_steps, text=text, reason="zero motion")
    turn = normalize_angle(angle)
    if distance <= 0.0 and turn == 0.0:
        # a full-circle turn and no move: nothing to do on a real base; the reference keeps going, so do we
        return Action(stop=False, turn_rad=0.0, forward_m=0.0, turn_steps=turn_steps, move_steps=move_steps,
                      text=text)
    return Action(stop=False, turn_rad=turn, forward_m=max(0.0, distance), turn_steps=turn_steps,
                  move_steps=move_steps, text=text)


def try_parse_action(text: str) -> Action:
    """`parse_action`, but a text the reference would raise on becomes STOP (the safe choice on a robot)."""
    try:
        return parse_action(text)
    except ActionParseError as exc:
        return Action.make_stop(text, reason=f"unparsable: {exc}")


def is_grammatical(text: str) -> bool:
    """True when the text is exactly one action string of the training grammar ("stop." or "turn ... steps.")."""
    return _STRICT.fullmatch(text.strip()) is not None


def apply_step_limit(action: Action, step_index: int, step_limit: int = DEFAULT_STEP_LIMIT) -> Action:
    """STOP at the episode's last step: the reference stops when `step_index` (0-based) reaches step_limit - 1."""
    if step_limit <= 0:
        raise ConfigError(f"step_limit must be >= 1 (the reference uses 50), got {step_limit}")
    if step_index >= step_limit - 1 and not action.stop:
        return Action.make_stop(action.text, reason=f"step limit {step_limit} reached")
    return action
