"""argparse `type=` checkers for numbers with a range, so `--seed -1` or `--max-frames 0` is a usage error (exit 2)
naming the option, instead of a silent default or a failure minutes later."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def int_at_least(minimum: int) -> Callable[[str], int]:
    """A whole number >= `minimum`."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    parse.__name__ = f"int>={minimum}"
    return parse


def float_in(low: float, high: float = math.inf, low_open: bool = False) -> Callable[[str], float]:
    """A finite number in [low, high] (or (low, high] with `low_open`)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value) or value < low or (low_open and value == low) or value > high:
            bracket = "(" if low_open else "["
            raise argparse.ArgumentTypeError(f"must be a finite number in {bracket}{low:g}, {high:g}], got {text}")
        return value

    parse.__name__ = "number"
    return parse


def folder_path(text: str) -> str:
    """A folder that is created if missing: refused when a file of that name (or on its path) is in the way."""
    from pathlib import Path

    p = Path(text)
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                raise argparse.ArgumentTypeError(f"{q} is a file, not a folder; give a folder (created if missing)")
            break
    return text


def nonblank_text(text: str) -> str:
    """Text with something in it: `--instruction ""` is a usage error, not a run with nothing to follow."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty; give the instruction in quotes, e.g. 'go to the kitchen'")
    return text


nonblank_text.__name__ = "text"


non_negative_int = int_at_least(0)
positive_int = int_at_least(1)
positive_float = float_in(0.0, low_open=True)
fraction = float_in(0.0, 1.0)
